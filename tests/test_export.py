"""Export to QPS and .mat: read back by HiGHS, scipy.io and qpbenchmark's layout."""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io as spio
import scipy.sparse as spa
from qpsolvers import Problem, solve_problem

from qpbench.export import qps as qps_module
from qpbench.export.__main__ import main as export_main
from qpbench.export.cli import add_parser, run
from qpbench.export.mat import MAT_INFINITY, mat_dict, read_mat, write_mat
from qpbench.export.qps import qps_text, read_highs, read_qps, write_qps
from qpbench.export.run import ExportConfig, ExportError, export_instances
from qpbench.fileio import sha256_file
from qpbench.instances.format import read_instance

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "problems" / "samples"
FAMILIES = ("fig1", "fig8", "fig8-n5", "experiment")


def sample_files(per_family: int = 3) -> list[Path]:
    """First, middle and last committed sample of every family."""
    out = []
    for family in FAMILIES:
        files = sorted((SAMPLES / family).glob("step_*.npz"))
        picks = {0, len(files) // 2, len(files) - 1}
        out += [files[i] for i in sorted(picks)][:per_family]
    return out


SAMPLE_FILES = sample_files()

#: HiGHS is an optional dependency (the ``mpc`` extra); without it the tests
#: that read QPS files with HiGHS are skipped, the others still run.
needs_highs = pytest.mark.skipif(
    importlib.util.find_spec("highspy") is None, reason="highspy is not installed"
)


def sample_id(path: Path) -> str:
    return f"{path.parent.name}/{path.stem}"


def dense(M) -> np.ndarray | None:
    if M is None:
        return None
    return M.toarray() if spa.issparse(M) else np.asarray(M)


def assert_same_problem(a: Problem, b: Problem) -> None:
    """Bitwise-equal arrays (dense view) and the same None entries."""
    for key in ("P", "q", "G", "h", "A", "b", "lb", "ub"):
        x, y = dense(getattr(a, key)), dense(getattr(b, key))
        assert (x is None) == (y is None), key
        if x is not None:
            assert x.shape == y.shape, key
            assert np.array_equal(x, y), key


def mixed_problem(constant_free: bool = True) -> Problem:
    """A small strictly convex QP with every kind of bound and both row types."""
    rng = np.random.default_rng(3)
    n = 7
    M = rng.standard_normal((n, n))
    P = M @ M.T + n * np.eye(n)
    P[0, 3] = P[3, 0] = 0.0  # a structural zero off the diagonal
    q = rng.standard_normal(n)
    G = rng.standard_normal((4, n))
    G[1, 2] = 0.0
    h = np.abs(rng.standard_normal(4)) + 1.0
    A = rng.standard_normal((2, n))
    b = rng.standard_normal(2) * 0.1
    #      free    lb only  ub only  both  fixed   lb=0   ub<0 only
    lb = np.array([-np.inf, -0.5, -np.inf, -1.0, 0.25, 0.0, -np.inf])
    ub = np.array([np.inf, np.inf, 0.75, 1.0, 0.25, 2.0, -0.125])
    return Problem(P, q, G, h, A, b, lb, ub)


def solve_highs(path: Path) -> tuple[str, np.ndarray, float]:
    """HiGHS's model status name, x and objective on a QPS file."""
    highs = read_highs(path)
    highs.run()
    status = highs.getModelStatus().name
    return status, np.array(highs.getSolution().col_value), highs.getInfo().objective_function_value


def assert_highs_agrees_with_quadprog(path: Path, problem: Problem) -> None:
    """Same x within 1e-6 where quadprog solves; infeasible for both where it does not.

    (fig8-n5 holds the steps right after the disturbance, where the RHC QP is
    infeasible and the loop falls back on a relaxed QP.)
    """
    status, x_highs, _ = solve_highs(path)
    reference = solve_problem(problem, "quadprog")
    if reference.found:
        assert status == "kOptimal"
        assert np.max(np.abs(x_highs - reference.x)) <= 1e-6
    else:
        assert status == "kInfeasible"


# --- QPS ---------------------------------------------------------------------------


@needs_highs
@pytest.mark.parametrize("path", SAMPLE_FILES, ids=sample_id)
def test_qps_highs_solution_matches_quadprog_on_npz(path: Path, tmp_path: Path) -> None:
    problem = read_instance(path).problem
    target = tmp_path / "step.qps"
    write_qps(target, problem, name=sample_id(path).replace("/", "_"))
    assert_highs_agrees_with_quadprog(target, problem)


def test_the_samples_cover_optimal_and_infeasible_instances() -> None:
    found = {solve_problem(read_instance(p).problem, "quadprog").found for p in SAMPLE_FILES}
    assert found == {True, False}


@needs_highs
@pytest.mark.parametrize("path", SAMPLE_FILES[::3], ids=sample_id)
def test_qps_values_reach_highs_bitwise(path: Path, tmp_path: Path) -> None:
    """Costs, matrix, row bounds and Hessian in HiGHS equal the npz exactly.

    Except that HiGHS drops matrix and Hessian entries below
    ``small_matrix_value`` (1e-12 at the least): A holds entries ~1e-20..1e-35
    and P ~1e-18, which the file keeps (read back by read_qps).
    """
    problem = read_instance(path).problem
    target = tmp_path / "step.qps"
    write_qps(target, problem)
    model = read_highs(target, small_matrix_value=1e-12).getModel()
    lp, hessian = model.lp_, model.hessian_
    n, m_in = problem.q.size, problem.h.size
    assert np.array_equal(np.array(lp.col_cost_), problem.q)
    assert np.all(np.array(lp.col_lower_) == -np.inf)
    assert np.all(np.array(lp.col_upper_) == np.inf)
    rows_lo, rows_up = np.array(lp.row_lower_), np.array(lp.row_upper_)
    assert np.all(rows_lo[:m_in] == -np.inf)
    assert np.array_equal(rows_up[:m_in], problem.h)
    assert np.array_equal(rows_lo[m_in:], problem.b)  # equality rows: l = u = b
    assert np.array_equal(rows_up[m_in:], problem.b)
    a = lp.a_matrix_
    matrix = spa.csc_matrix(
        (np.array(a.value_), np.array(a.index_), np.array(a.start_)), shape=(lp.num_row_, n)
    )
    stacked = np.vstack([problem.G, problem.A])
    tiny = np.abs(stacked) < 1e-12
    assert np.array_equal(matrix.toarray(), np.where(tiny, 0.0, stacked))
    assert np.array_equal(dense(read_qps(target).problem.A), problem.A)  # the file has them
    lower = spa.csc_matrix(
        (np.array(hessian.value_), np.array(hessian.index_), np.array(hessian.start_)),
        shape=(n, n),
    )
    tril = np.tril(problem.P)  # P's many ~1e-18 entries (rounding noise) are dropped too
    assert np.array_equal(lower.toarray(), np.where(np.abs(tril) < 1e-12, 0.0, tril))
    assert np.array_equal(dense(read_qps(target).problem.P), problem.P)
    assert lp.offset_ == 0.0


@pytest.mark.parametrize("path", SAMPLE_FILES, ids=sample_id)
def test_qps_own_reader_round_trip_is_exact(path: Path, tmp_path: Path) -> None:
    problem = read_instance(path).problem
    write_qps(tmp_path / "step.qps", problem)
    assert_same_problem(read_qps(tmp_path / "step.qps").problem, problem)


def test_qps_formatting_cache_follows_a_changed_g(tmp_path: Path) -> None:
    """G's lines are formatted once per distinct G: a changed entry must show."""
    problem = read_instance(SAMPLE_FILES[0]).problem
    write_qps(tmp_path / "a.qps", problem)
    G = problem.G.copy()
    G[3, 1] = 0.125
    G[0, 0] = 0.0
    changed = Problem(problem.P, problem.q, G, problem.h, problem.A, problem.b)
    write_qps(tmp_path / "b.qps", changed)
    write_qps(tmp_path / "c.qps", problem)
    assert_same_problem(read_qps(tmp_path / "b.qps").problem, changed)
    assert_same_problem(read_qps(tmp_path / "c.qps").problem, problem)
    assert (tmp_path / "a.qps").read_bytes() == (tmp_path / "c.qps").read_bytes()


@needs_highs
def test_qps_objective_constant_sign_as_highs_reads_it(tmp_path: Path) -> None:
    problem = mixed_problem()
    constant = 3.25
    write_qps(tmp_path / "c.qps", problem, constant=constant)
    text = (tmp_path / "c.qps").read_text()
    assert "    RHS  OBJ  -3.25\n" in text  # the RHS of the objective row is minus the constant
    highs = read_highs(tmp_path / "c.qps")
    assert highs.getModel().lp_.offset_ == constant
    highs.run()
    x = np.array(highs.getSolution().col_value)
    expected = 0.5 * x @ problem.P @ x + problem.q @ x + constant
    assert highs.getInfo().objective_function_value == pytest.approx(expected, abs=1e-9)
    assert read_qps(tmp_path / "c.qps").constant == constant
    write_qps(tmp_path / "zero.qps", problem)
    assert "RHS  OBJ" not in (tmp_path / "zero.qps").read_text()


@needs_highs
def test_qps_bounds_free_infinite_fixed_and_equality_rows(tmp_path: Path) -> None:
    problem = mixed_problem()
    write_qps(tmp_path / "b.qps", problem)
    text = (tmp_path / "b.qps").read_text()
    bounds = text[text.index("BOUNDS\n") : text.index("QUADOBJ\n")].splitlines()[1:]
    assert bounds == [
        " FR BND  x0",
        " LO BND  x1  -0.5",
        " PL BND  x1",
        " MI BND  x2",
        " UP BND  x2  0.75",
        " LO BND  x3  -1.0",
        " UP BND  x3  1.0",
        " FX BND  x4  0.25",
        " LO BND  x5  0.0",
        " UP BND  x5  2.0",
        " MI BND  x6",
        " UP BND  x6  -0.125",
    ]
    rows = text[text.index("ROWS\n") : text.index("COLUMNS\n")].splitlines()[1:]
    assert rows == [" N  OBJ", " L  G0", " L  G1", " L  G2", " L  G3", " E  A0", " E  A1"]
    lp = read_highs(tmp_path / "b.qps").getModel().lp_
    assert np.array_equal(np.array(lp.col_lower_), problem.lb)
    assert np.array_equal(np.array(lp.col_upper_), problem.ub)
    assert np.array_equal(np.array(lp.row_lower_)[4:], problem.b)
    assert_highs_agrees_with_quadprog(tmp_path / "b.qps", problem)
    assert_same_problem(read_qps(tmp_path / "b.qps").problem, problem)


@needs_highs
def test_quadobj_is_the_lower_triangle_with_the_diagonal_once(tmp_path: Path) -> None:
    problem = mixed_problem()
    write_qps(tmp_path / "q.qps", problem)
    text = (tmp_path / "q.qps").read_text()
    lines = text[text.index("QUADOBJ\n") : text.index("ENDATA")].splitlines()[1:]
    entries = [(int(c[1:]), int(r[1:]), float(v)) for c, r, v in map(str.split, lines)]
    assert all(row >= col for col, row, _ in entries)
    assert entries == sorted(entries, key=lambda e: (e[0], e[1]))  # column by column
    lower = np.tril(problem.P)
    assert len(entries) == np.count_nonzero(lower)
    assert sum(1 for col, row, _ in entries if col == row) == 7
    assert all(lower[row, col] == value for col, row, value in entries)
    hessian = read_highs(tmp_path / "q.qps").getModel().hessian_
    assert np.array_equal(np.array(hessian.value_), lower.T[lower.T != 0])


@needs_highs
def test_both_triangles_would_double_the_off_diagonal_in_highs(tmp_path: Path) -> None:
    """Why only the lower triangle: HiGHS sums the mirrored entries (so would the test)."""
    problem = mixed_problem()
    write_qps(tmp_path / "q.qps", problem)
    text = (tmp_path / "q.qps").read_text()
    head, quad = text.split("QUADOBJ\n")
    extra = [f"    {r}  {c}  {v}" for c, r, v in map(str.split, quad.splitlines()[:-1]) if c != r]
    (tmp_path / "both.qps").write_text(
        head + "QUADOBJ\n" + quad.replace("ENDATA\n", "") + "\n".join(extra) + "\nENDATA\n"
    )
    hessian = read_highs(tmp_path / "both.qps").getModel().hessian_
    lower = np.tril(problem.P, -1).T
    doubled = spa.csc_matrix(
        (np.array(hessian.value_), np.array(hessian.index_), np.array(hessian.start_)),
        shape=(7, 7),
    ).toarray()
    assert np.allclose(np.tril(doubled, -1), 2 * lower.T)


def test_number_strings_read_back_exactly_with_both_formatters() -> None:
    rng = np.random.default_rng(0)
    values = np.concatenate(
        [
            rng.standard_normal(2000) * 10.0 ** rng.integers(-300, 300, 2000),
            [0.0, -0.0, 5e-324, 1e-320, 1.7976931348623157e308, 1e16, 0.1, 1e-5, 2.0**53],
        ]
    )
    formatters = [qps_module._numbers_repr, qps_module._numbers_orjson]
    for fmt in formatters:
        back = np.array([float(s) for s in fmt(values)])
        assert np.array_equal(back, values)
        assert np.array_equal(np.signbit(back), np.signbit(values))
        assert all(" " not in s and "," not in s for s in fmt(values))


def test_qps_with_repr_numbers_is_the_same_problem(monkeypatch, tmp_path: Path) -> None:
    problem = read_instance(SAMPLE_FILES[0]).problem
    fast = qps_text(problem)
    monkeypatch.setattr(qps_module, "_numbers", qps_module._numbers_repr)
    slow = qps_text(problem)
    (tmp_path / "a.qps").write_text(fast)
    (tmp_path / "b.qps").write_text(slow)
    assert_same_problem(read_qps(tmp_path / "a.qps").problem, read_qps(tmp_path / "b.qps").problem)


def test_qps_rejects_what_it_cannot_hold() -> None:
    problem = mixed_problem()
    bad = Problem(problem.P, problem.q, problem.G, np.full(4, np.inf), problem.A, problem.b)
    with pytest.raises(ValueError, match="'h' has non-finite"):
        qps_text(bad)
    with pytest.raises(ValueError, match="one word"):
        qps_text(problem, name="two words")


# --- sparse formulation ------------------------------------------------------------------


class NoDense(spa.csc_matrix):
    """A CSC matrix that fails the test if anything densifies it."""

    def toarray(self, *args, **kwargs):
        raise AssertionError("densified")

    todense = toarray

    def __array__(self, *args, **kwargs):
        raise AssertionError("densified")


def sparse_problem() -> tuple[Problem, Problem]:
    """The mixed problem with sparse P, G, A that refuse densification, and a dense twin."""
    dense_problem = mixed_problem()
    sparse = Problem(
        NoDense(dense_problem.P),
        dense_problem.q,
        NoDense(dense_problem.G),
        dense_problem.h,
        NoDense(dense_problem.A),
        dense_problem.b,
        dense_problem.lb,
        dense_problem.ub,
    )
    return sparse, dense_problem


@needs_highs
def test_sparse_problem_writes_without_densifying(tmp_path: Path) -> None:
    sparse, dense_problem = sparse_problem()
    write_qps(tmp_path / "s.qps", sparse)
    write_mat(tmp_path / "s.mat", sparse)
    assert (tmp_path / "s.qps").read_text() == qps_text(dense_problem)
    back, _ = read_mat(tmp_path / "s.mat", dense=True)
    assert_same_problem(back, dense_problem)
    assert_highs_agrees_with_quadprog(tmp_path / "s.qps", dense_problem)


def test_sparse_explicit_zeros_and_unsorted_indices() -> None:
    # column 0 lists row 1 before row 0, and (0, 0) is an explicit zero
    P = spa.csc_matrix(
        (np.array([2.0, 0.0, 2.0, 3.0]), np.array([1, 0, 0, 1]), np.array([0, 2, 4])),
        shape=(2, 2),
    )
    problem = Problem(P, np.zeros(2))
    text = qps_text(problem)
    quad = text[text.index("QUADOBJ\n") :].splitlines()[1:-1]
    assert quad == ["    x0  x1  2.0", "    x1  x1  3.0"]


# --- .mat --------------------------------------------------------------------------------


@pytest.mark.parametrize("path", SAMPLE_FILES, ids=sample_id)
def test_mat_round_trip_is_exact(path: Path, tmp_path: Path) -> None:
    problem = read_instance(path).problem
    write_mat(tmp_path / "step.mat", problem)
    back, constant = read_mat(tmp_path / "step.mat", dense=True)
    assert constant == 0.0
    assert_same_problem(back, problem)
    for key in ("P", "G", "A"):
        assert isinstance(getattr(back, key), np.ndarray)


@pytest.mark.parametrize("path", SAMPLE_FILES[::3], ids=sample_id)
def test_mat_layout_is_what_the_maros_meszaros_loader_reads(path: Path, tmp_path: Path) -> None:
    """The reads of maros_meszaros_qpbenchmark's loader, step by step, on our file."""
    problem = read_instance(path).problem
    write_mat(tmp_path / "step.mat", problem)
    mat = spio.loadmat(tmp_path / "step.mat")
    assert spa.issparse(mat["P"]) and spa.issparse(mat["A"])  # stored sparse
    P = mat["P"].astype(float).tocsc()
    q = mat["q"].T.flatten().astype(float)
    A = mat["A"].astype(float).tocsc()
    lo = mat["l"].T.flatten().astype(float)
    up = mat["u"].T.flatten().astype(float)
    n = mat["n"].T.flatten().astype(int)[0]
    m = mat["m"].T.flatten().astype(int)[0]
    assert A.shape == (m, n)
    assert float(mat["r"].reshape(-1)[0]) == 0.0
    n_in, n_eq = problem.G.shape[0], problem.A.shape[0]
    assert m == n_in + n_eq + n
    assert np.array_equal(A[m - n :].toarray(), np.eye(n))  # bounds: the last n rows
    assert np.all(lo[m - n :] == -MAT_INFINITY) and np.all(up[m - n :] == MAT_INFINITY)
    assert np.all(lo[:n_in] == -MAT_INFINITY)
    lo[lo < -9e19] = -np.inf
    up[up > 9e19] = np.inf
    C, lc, uc = A[: m - n], lo[: m - n], up[: m - n]
    equal = uc - lc < 1e-10
    assert np.array_equal(np.flatnonzero(equal), np.arange(n_in, n_in + n_eq))
    assert np.array_equal(C[np.flatnonzero(equal)].toarray(), problem.A)
    assert np.array_equal(uc[equal], problem.b)
    assert np.array_equal(C[np.flatnonzero(~equal)].toarray(), problem.G)
    assert np.array_equal(uc[~equal], problem.h)
    assert np.array_equal(P.toarray(), problem.P) and np.array_equal(q, problem.q)


def test_mat_bounds_constant_and_infinities(tmp_path: Path) -> None:
    problem = mixed_problem()
    write_mat(tmp_path / "m.mat", problem, constant=-1.5)
    variables = mat_dict(problem, constant=-1.5)
    assert variables["l"][-7:, 0].tolist() == [-1e20, -0.5, -1e20, -1.0, 0.25, 0.0, -1e20]
    assert variables["u"][-7:, 0].tolist() == [1e20, 1e20, 0.75, 1.0, 0.25, 2.0, -0.125]
    back, constant = read_mat(tmp_path / "m.mat", dense=True)
    assert constant == -1.5
    assert_same_problem(back, problem)
    with pytest.raises(ValueError, match="9e19"):
        mat_dict(Problem(problem.P, problem.q, problem.G, np.full(4, 9.5e19)))


# --- driver, CLI, bad input ------------------------------------------------------------


def make_dump(tmp_path: Path) -> Path:
    """A dump root with fig1 (5 files, one truncated, one with NaN) and fig8-n5 (2 files)."""
    root = tmp_path / "dumps"
    for family, count in (("fig1", 5), ("fig8-n5", 2)):
        folder = root / family
        folder.mkdir(parents=True)
        for path in sorted((SAMPLES / family).glob("step_*.npz"))[:count]:
            shutil.copy(path, folder / path.name)
        manifest = json.loads((SAMPLES / family / "manifest.json").read_text())
        names = {p.name for p in folder.glob("*.npz")}
        manifest["files"] = [f for f in manifest["files"] if f["name"] in names]
        (folder / "manifest.json").write_text(json.dumps(manifest))
    fig1 = sorted((root / "fig1").glob("step_*.npz"))
    data = fig1[1].read_bytes()
    fig1[1].write_bytes(data[: len(data) // 2])  # truncated
    with np.load(fig1[3], allow_pickle=True) as npz:
        arrays = {k: npz[k] for k in npz.files if npz[k].dtype != object}
    arrays["q"] = arrays["q"].copy()
    arrays["q"][5] = np.nan
    np.savez(fig1[3], lb=np.array(None), ub=np.array(None), **arrays)
    manifest_path = root / "fig1" / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    for entry in manifest["files"]:  # both were rewritten on purpose: refresh their hashes
        if entry["name"] in (fig1[1].name, fig1[3].name):
            entry["sha256"] = sha256_file(root / "fig1" / entry["name"])
    manifest_path.write_text(json.dumps(manifest))
    return root


@pytest.mark.parametrize("fmt", ["qps", "mat"])
def test_export_skips_bad_files_by_name_and_writes_the_rest(fmt: str, tmp_path: Path) -> None:
    root = make_dump(tmp_path)
    out = tmp_path / "out"
    summary = export_instances(ExportConfig(inputs=(root,), format=fmt, out=out, jobs=1))
    assert [s.source for s in summary.skipped] == ["fig1/step_00050.npz", "fig1/step_00150.npz"]
    assert "unreadable" in summary.skipped[0].reason
    assert "NaN" in summary.skipped[1].reason
    assert summary.exported == [
        f"fig1/step_00000.{fmt}",
        f"fig1/step_00100.{fmt}",
        f"fig1/step_00200.{fmt}",
        f"fig8-n5/step_00198.{fmt}",
        f"fig8-n5/step_00199.{fmt}",
    ]
    written = sorted(
        p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file() and p.name != ".lock"
    )
    assert written == sorted([*summary.exported, "manifest.json"])  # no temporary left
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] is True and manifest["export_format"] == fmt
    assert [f["file"] for f in manifest["files"]] == summary.exported
    for entry in manifest["files"]:
        assert entry["source"] == entry["file"].rsplit(".", 1)[0] + ".npz"
        assert entry["sha256"] == sha256_file(root / entry["source"])
    assert manifest["scenarios"]["fig1"]["scenario"]["N"] == 5
    assert manifest["scenarios"]["fig8-n5"]["scenario"]["name"] == "fig8-n5"
    assert [s["source"] for s in manifest["skipped"]] == [s.source for s in summary.skipped]


def test_an_unforeseen_reader_error_is_a_skip_too(monkeypatch, tmp_path: Path) -> None:
    from qpbench.export import run as run_module

    real = run_module.read_instance

    def flaky(path):
        if Path(path).name == "step_00199.npz":
            raise RuntimeError("bad zip member")
        return real(path)

    monkeypatch.setattr(run_module, "read_instance", flaky)
    config = ExportConfig(inputs=(SAMPLES / "fig8-n5",), format="mat", out=tmp_path)
    summary = export_instances(config)
    assert [(s.source, s.reason) for s in summary.skipped] == [
        ("fig8-n5/step_00199.npz", "unreadable (RuntimeError: bad zip member)")
    ]
    assert len(summary.exported) == 12


def test_export_rejects_a_file_that_differs_from_its_manifest(tmp_path: Path) -> None:
    root = make_dump(tmp_path)
    folder = root / "fig8-n5"
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["files"][0]["sha256"] = "0" * 64
    (folder / "manifest.json").write_text(json.dumps(manifest))
    summary = export_instances(ExportConfig(inputs=(folder,), format="qps", out=tmp_path / "o"))
    assert [(s.source, s.reason) for s in summary.skipped] == [
        ("fig8-n5/step_00198.npz", "sha256 differs from manifest.json")
    ]
    assert summary.exported == ["fig8-n5/step_00199.qps"]  # a scenario folder as input


def test_one_output_folder_holds_one_format(tmp_path: Path) -> None:
    config = ExportConfig(inputs=(SAMPLES / "fig8-n5",), format="qps", out=tmp_path)
    export_instances(config)
    assert len(export_instances(config).exported) == 13  # the same format again: fine
    with pytest.raises(ExportError, match="holds a qps export"):
        export_instances(ExportConfig(inputs=config.inputs, format="mat", out=tmp_path))
    assert json.loads((tmp_path / "manifest.json").read_text())["export_format"] == "qps"


def test_export_in_two_processes_gives_the_same_files(tmp_path: Path) -> None:
    one = export_instances(ExportConfig(inputs=(SAMPLES / "fig1",), out=tmp_path / "a", jobs=1))
    two = export_instances(ExportConfig(inputs=(SAMPLES / "fig1",), out=tmp_path / "b", jobs=2))
    assert one.exported == two.exported and len(one.exported) == 20
    for name in one.exported:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_a_failing_write_leaves_no_file(monkeypatch, tmp_path: Path) -> None:
    problem = mixed_problem()

    def broken_savemat(handle, *args, **kwargs):
        handle.write(b"MATLAB 5.0 partial")
        raise OSError("disk full")

    monkeypatch.setattr(spio, "savemat", broken_savemat)
    with pytest.raises(OSError, match="disk full"):
        write_mat(tmp_path / "x.mat", problem)
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "x.mat").write_bytes(b"previous export")
    with pytest.raises(OSError, match="disk full"):
        write_mat(tmp_path / "x.mat", problem)
    assert list(tmp_path.iterdir()) == [tmp_path / "x.mat"]
    assert (tmp_path / "x.mat").read_bytes() == b"previous export"  # untouched


@pytest.mark.parametrize("fmt", ["qps", "mat"])
def test_files_are_written_under_a_per_process_temporary_name(
    fmt: str, monkeypatch, tmp_path: Path
) -> None:
    renames: list[tuple[str, str]] = []
    real_replace = os.replace

    def spy_replace(src, dst):
        renames.append((str(src), str(dst)))
        assert Path(src).stat().st_size > 0 and not Path(dst).exists()
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy_replace)
    target = tmp_path / f"x.{fmt}"
    (write_qps if fmt == "qps" else write_mat)(target, mixed_problem())
    assert renames == [(str(tmp_path / f".x.{fmt}.{os.getpid()}.tmp"), str(target))]
    assert sorted(tmp_path.iterdir()) == [target]

    def failing_replace(src, dst):
        raise OSError("rename failed")

    monkeypatch.setattr(os, "replace", failing_replace)
    target.write_bytes(b"previous export")
    with pytest.raises(OSError, match="rename failed"):
        (write_qps if fmt == "qps" else write_mat)(target, mixed_problem())
    assert sorted(tmp_path.iterdir()) == [target]  # the temporary file is gone
    assert target.read_bytes() == b"previous export"


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="qpbench")
    add_parser(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(argv)


def test_cli_run_exit_status_and_one_stderr_line_per_bad_file(capsys, tmp_path: Path) -> None:
    root = make_dump(tmp_path)
    args = parse(["export", str(root), "--format", "mat", "--out", str(tmp_path / "o")])
    assert args.func is run
    assert run(args) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 2 and "Traceback" not in captured.err
    assert lines[0].startswith("qpbench export: skipped fig1/step_00050.npz: ")
    assert lines[1].startswith("qpbench export: skipped fig1/step_00150.npz: ")
    assert captured.out.startswith("exported 5 instances as mat to ")
    good = parse(["export", str(SAMPLES / "fig8-n5"), "--format", "qps", "--out", str(tmp_path)])
    assert run(good) == 0


def test_cli_usage_errors(tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="no such folder"):
        run(parse(["export", str(tmp_path / "missing"), "--format", "qps"]))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ExportError, match="no step_"):
        run(parse(["export", str(tmp_path / "empty"), "--format", "qps"]))
    with pytest.raises(SystemExit):
        parse(["export", str(tmp_path), "--format", "lp"])


def test_python_m_entry_point(tmp_path: Path) -> None:
    root = make_dump(tmp_path)
    done = subprocess.run(
        [sys.executable, "-m", "qpbench.export", str(root / "fig1"), "--format", "qps"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.splitlines()) == 2 and "Traceback" not in done.stderr
    assert len(list((tmp_path / "exports" / "fig1").glob("*.qps"))) == 3


def test_main_turns_bad_input_into_one_line_and_status_2(capsys, tmp_path: Path) -> None:
    assert export_main([str(tmp_path / "nope"), "--format", "mat"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no such folder" in err and "Traceback" not in err


# --- qpbenchmark test set over the .mat files ----------------------------------------------


def test_qpbenchmark_test_set_over_exported_mat_files(monkeypatch, tmp_path: Path) -> None:
    qpbenchmark_utils = pytest.importorskip("qpbenchmark.utils")
    out = tmp_path / "mat"
    inputs = (SAMPLES / "fig8-n5", SAMPLES / "experiment")
    export_instances(ExportConfig(inputs=inputs, format="mat", out=out))
    monkeypatch.setenv("QPBENCH_MAT_DIR", str(out))
    monkeypatch.delenv("QPBENCH_ONLY_SCENARIOS", raising=False)
    spec = importlib.util.spec_from_file_location("qpbench_mat", REPO / "problems/qpbench_mat.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    test_set = module.QpbenchMat()
    problems = list(test_set)
    assert len(problems) == 23 == test_set.count_problems()
    assert problems[0].name == "experiment_step_00000"
    assert problems[-1].name == "fig8-n5_step_00210"
    first = read_instance(SAMPLES / "experiment" / "step_00000.npz").problem
    assert_same_problem(problems[0], first)
    assert all(isinstance(p.P, np.ndarray) and isinstance(p.G, np.ndarray) for p in problems)
    solution, _ = qpbenchmark_utils.time_solve_problem(problems[0], "quadprog")  # dense solver
    assert solution.found
    monkeypatch.setenv("QPBENCH_ONLY_SCENARIOS", "fig8-n5")
    assert len(list(module.QpbenchMat())) == 13
