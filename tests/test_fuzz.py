"""Generated bad input: scenario tables and instance files.

Whatever the bytes, the validators either accept the input or raise the error
of their kind with a one-line message, and the command line answers with exit
status 0 or 2, one line on stderr, no traceback, and nothing written for
invalid input. Example budgets are fixed, so the module runs in well under a
minute.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from qpbench.cli import app
from qpbench.errors import EXIT_BAD_INPUT, EXIT_OK, InstanceError, ScenarioError
from qpbench.instances.format import QP_KEYS, read_instance
from qpbench.model import scenario as scenario_module
from qpbench.model.scenario import Scenario, load_scenario

pytestmark = pytest.mark.filterwarnings("ignore")

ROOT = Path(__file__).resolve().parents[1]
QUIET = {"deadline": None, "database": None, "suppress_health_check": list(HealthCheck)}
#: Examples of the in-process tests; ``QPBENCH_FUZZ_EXAMPLES=5000`` for a longer hunt.
FAST = settings(max_examples=int(os.environ.get("QPBENCH_FUZZ_EXAMPLES", "150")), **QUIET)
CLI = settings(max_examples=4, **QUIET)

# ------------------------------------------------------------ TOML from dicts

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _string(text: str) -> str:
    """A TOML basic string (JSON's escapes, but no surrogate pairs, and DEL escaped)."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _key(key: str) -> str:
    return key if _BARE.match(key) else _string(key)


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value != value:
            return "nan"
        if value in (float("inf"), float("-inf")):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(type(value))


def to_toml(data: dict[str, Any]) -> str:
    """TOML text of a dict: scalars first, then one ``[table]`` per dict value.

    The ``"extra"`` entry (a dict) holds unknown top-level keys, if any.
    """
    data = {**data.get("extra", {}), **{k: v for k, v in data.items() if k != "extra"}}
    lines = [f"{_key(k)} = {_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for key, table in data.items():
        if isinstance(table, dict):
            lines.append(f"[{_key(key)}]")
            lines += [f"{_key(k)} = {_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


numbers = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, 5, 0.01, 0.001, 10.0, 1e-12, 1e308, -1, 1e4, 99999999999999999999]),
)
text = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=20)
scalars = st.one_of(numbers, st.booleans(), text)
values = st.one_of(scalars, st.lists(scalars, max_size=8))


def mostly(valid: st.SearchStrategy, fuzz: st.SearchStrategy) -> st.SearchStrategy:
    """``valid`` seven times in eight, else ``fuzz``, so that the later checks run too."""
    return st.integers(0, 7).flatmap(lambda i: fuzz if i == 0 else valid)


small = st.one_of(st.integers(1, 12), st.sampled_from([0.01, 0.005, 0.02, 2.0, 10.0, 100.0]))
names = mostly(
    st.from_regex(r"\A[a-z0-9_-]{1,20}\Z"),
    st.one_of(st.sampled_from(["", "UPPER", "x" * 300, "../../etc", "é"]), text, numbers),
)
delta = st.lists(st.floats(-1, 1), min_size=7, max_size=7)
trajectory = st.fixed_dictionaries(
    {},
    optional={
        "kind": mostly(st.sampled_from(["flower", "circle"]), values),
        "radius": mostly(st.floats(0.01, 0.3), numbers),
        "zzz": values,
    },
)
disturbance = st.fixed_dictionaries(
    {},
    optional={
        "time": mostly(st.floats(0, 5), numbers),
        "delta": mostly(delta, st.one_of(values, st.lists(numbers, min_size=7, max_size=7))),
    },
)
gains = st.dictionaries(
    st.sampled_from(["alpha_v", "alpha_p", "kappa_p", "beta_v", "rho", "k_theta", "zzz"]),
    mostly(st.floats(0.1, 1.0), numbers),
    max_size=3,
)
scenario_dicts = st.fixed_dictionaries(
    {"name": names, "extra": st.dictionaries(text, values, max_size=1)},
    optional={
        "scheme": mostly(st.sampled_from(["rhc", "man", "mvn"]), values),
        "description": mostly(text, numbers),
        "tau": mostly(st.sampled_from([0.01, 0.005, 0.02]), numbers),
        "duration": mostly(st.sampled_from([1.0, 2.0, 10.0]), numbers),
        "N": mostly(st.integers(1, 20), numbers),
        "Nu": mostly(st.integers(1, 5), numbers),
        "Q": mostly(small, numbers),
        "R1": mostly(small, numbers),
        "R2": mostly(small, numbers),
        "trajectory": mostly(trajectory, values),
        "disturbance": mostly(disturbance, values),
        "man": mostly(gains, values),
        "mvn": mostly(gains, values),
    },
)


def _one_line(message: str) -> bool:
    """One short line, by every line break a terminal or ``splitlines`` knows."""
    return len(message.strip().splitlines()) == 1 and len(message) < 1000


@FAST
@given(scenario_dicts)
def test_scenario_tables_are_valid_or_one_error(data: dict[str, Any]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_text(to_toml(data), encoding="utf-8")
        try:
            scenario = load_scenario(path)
        except ScenarioError as exc:
            assert _one_line(str(exc)), str(exc)
            assert str(path) in str(exc)
            return
    assert isinstance(scenario, Scenario)
    assert 1 <= scenario.n_steps <= scenario_module.MAX_STEPS
    assert len(scenario.name) <= scenario_module.MAX_NAME_LENGTH
    n, rows = scenario_module.qp_size(scenario.N, scenario.Nu)
    assert 8 * n * rows <= scenario_module.MAX_QP_BYTES


@FAST
@given(st.binary(max_size=400), st.sampled_from(["", "name = 'x'\n", "\ufeff", "\x00"]))
def test_scenario_bytes_are_valid_or_one_error(data: bytes, prefix: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_bytes(prefix.encode("utf-8") + data)
        try:
            load_scenario(path)
        except ScenarioError as exc:
            assert _one_line(str(exc)), str(exc)


def _main(argv: list[str]) -> tuple[int, str]:
    """``qpbench ARGV`` in this process; (status, stderr)."""
    err = io.StringIO()
    previous = signal.getsignal(signal.SIGTERM)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = app.main(argv)
    finally:
        signal.signal(signal.SIGTERM, previous)
    return code, err.getvalue()


def _invalid(text: str, folder: Path) -> bool:
    path = folder / "probe.toml"
    path.write_text(text, encoding="utf-8")
    try:
        load_scenario(path)
    except ScenarioError:
        return True
    return False


@CLI
@given(scenario_dicts)
def test_dump_of_an_invalid_scenario_writes_nothing(data: dict[str, Any]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        text = to_toml(data)
        assume(_invalid(text, folder))
        path = folder / "fuzz.toml"
        path.write_text(text, encoding="utf-8")
        out = folder / "out"
        code, err = _main(["dump", str(path), "--out", str(out), "--no-progress"])
        assert code == EXIT_BAD_INPUT
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
        assert not out.exists()


@settings(max_examples=2, **QUIET)
@given(scenario_dicts, st.binary(min_size=1, max_size=50))
def test_cli_subprocess_on_bad_scenarios(data: dict[str, Any], garbage: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        text = to_toml(data)
        assume(_invalid(text, folder))
        good = folder / "fuzz.toml"
        good.write_text(text, encoding="utf-8")
        bad = folder / "bytes.toml"
        bad.write_bytes(b"\xff\xfe" + garbage)
        out = folder / "out"
        result = subprocess.run(
            [sys.executable, "-m", "qpbench", "dump", str(good), str(bad), "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=ROOT,
        )
        assert result.returncode == EXIT_BAD_INPUT, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1, result.stderr
        assert "Traceback" not in result.stderr
        assert not out.exists()


# ------------------------------------------------------------- instance files

dtypes = st.sampled_from(["float64", "float32", "int64", "bool", "complex128", "U3", "object"])


@st.composite
def arrays(draw: st.DrawFn) -> np.ndarray:
    dtype = draw(dtypes)
    if dtype == "object":
        return np.array(None)
    shape = tuple(draw(st.lists(st.integers(0, 4), max_size=3)))
    size = int(np.prod(shape)) if shape else 1
    raw = draw(
        st.lists(
            st.one_of(
                st.floats(allow_nan=True, allow_infinity=True, width=64),
                st.integers(-(2**31), 2**31),
            ),
            min_size=size,
            max_size=size,
        )
    )
    data = np.array(raw, dtype=np.float64).reshape(shape)
    with np.errstate(all="ignore"):
        if dtype == "U3":
            return data.astype(str).astype("U3")
        if dtype in ("int64", "bool"):
            return np.nan_to_num(data, nan=0, posinf=1, neginf=-1).clip(-1e9, 1e9).astype(dtype)
        return data.astype(dtype)


def _good_members(n: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(n)
    M = rng.standard_normal((n, n))
    return {
        "P": M @ M.T + np.eye(n),
        "q": rng.standard_normal(n),
        "G": np.vstack([np.eye(n), -np.eye(n)]),
        "h": np.ones(2 * n),
        "A": np.array(None),
        "b": np.array(None),
        "lb": np.array(None),
        "ub": np.array(None),
    }


@st.composite
def instance_bytes(draw: st.DrawFn) -> bytes:
    members = _good_members(draw(st.integers(1, 4)))
    for key in draw(st.lists(st.sampled_from([*QP_KEYS, "k", "extra"]), max_size=4)):
        members[key] = draw(arrays())
    for key in draw(st.lists(st.sampled_from(QP_KEYS), max_size=2)):
        members.pop(key, None)
    buffer = io.BytesIO()
    np.savez(buffer, **members)
    data = buffer.getvalue()
    cut = draw(st.one_of(st.none(), st.integers(0, len(data))))
    if cut is not None:
        data = data[:cut]
    flips = draw(st.lists(st.integers(0, max(len(data) - 1, 0)), max_size=3))
    if data:
        raw = bytearray(data)
        for i in flips:
            raw[i] ^= 0xFF
        data = bytes(raw)
    return data


@FAST
@given(st.one_of(instance_bytes(), st.binary(max_size=200)))
def test_instance_files_are_valid_or_one_error(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "step_00000.npz"
        path.write_bytes(data)
        try:
            stored = read_instance(path)
        except InstanceError as exc:
            assert _one_line(str(exc)), str(exc)
            assert "allow_pickle" not in str(exc)
            return
    problem = stored.problem
    n = problem.q.shape[0]
    assert problem.P.shape == (n, n)
    assert np.all(np.isfinite(problem.P)) and np.all(np.isfinite(problem.q))
    if problem.G is not None:
        assert problem.G.shape == (problem.h.shape[0], n)


@settings(max_examples=3, **QUIET)
@given(instance_bytes())
def test_solve_on_a_fuzzed_instance_is_0_or_2(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "dump" / "toy").mkdir(parents=True)
        (folder / "dump" / "toy" / "step_00000.npz").write_bytes(data)
        try:
            read_instance(folder / "dump" / "toy" / "step_00000.npz")
            valid = True
        except InstanceError:
            valid = False
        out = folder / "res"
        code, err = _main(
            [
                *("solve", str(folder / "dump"), "--solvers", "quadprog", "--settings"),
                *("default", "--start", "cold", "--repeats", "1", "--no-progress"),
                *("--out", str(out)),
            ]
        )
        assert code in (EXIT_OK, EXIT_BAD_INPUT), err
        assert "Traceback" not in err
        assert len(err.strip().splitlines()) <= 1, err
        assert code == (EXIT_OK if valid else EXIT_BAD_INPUT), err
        if not valid:
            assert not (out / "references").exists()  # nothing computed for it


def test_zip_of_garbage_members_is_one_error(tmp_path: Path) -> None:
    path = tmp_path / "step_00000.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("P.npy", b"\x93NUMPY garbage")
        archive.writestr("q.npy", b"")
    with pytest.raises(InstanceError) as info:
        read_instance(path)
    assert _one_line(str(info.value)) and "allow_pickle" not in str(info.value)


# ------------------------------------------------------ instance metadata

METADATA_KEYS = ("tau", "t", "k", "N", "Nu", "theta", "u_prev", "r_d", "Q_diag", "scheme")


@st.composite
def metadata(draw: st.DrawFn) -> dict[str, np.ndarray]:
    """Metadata members of every type and range: numbers, strings, arrays, NaN, ..."""
    meta: dict[str, np.ndarray] = {}
    for key in draw(st.lists(st.sampled_from(METADATA_KEYS), min_size=1, max_size=4)):
        meta[key] = draw(
            st.one_of(
                arrays(),
                st.floats(allow_nan=True, allow_infinity=True).map(np.float64),
                st.integers(-(2**40), 2**40).map(np.int64),
                st.sampled_from(["rhc", "man", "fast", ""]).map(np.array),
            )
        )
    return meta


@FAST
@given(metadata())
def test_instance_metadata_is_valid_or_one_error(meta: dict[str, np.ndarray]) -> None:
    from qpbench.instances.load import load_instance

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "step_00000.npz"
        members = {**_good_members(3), **{k: v for k, v in meta.items() if v.dtype != object}}
        np.savez(path, **members)
        try:
            _, loaded, _ = load_instance(path)
        except InstanceError as exc:
            assert _one_line(str(exc)), str(exc)
            return
    if "tau" in loaded:  # what the runner reads back: a finite deadline > 0
        tau = float(loaded["tau"])
        assert np.isfinite(tau) and tau > 0
    for key in ("N", "Nu", "k"):
        if key in loaded:
            assert int(loaded[key]) == float(loaded[key]) >= 0


# ---------------------------------------------------- numeric CLI options

NUMERIC_OPTIONS = [
    (["solve", "D"], "--time-limit"),
    (["solve", "D"], "--reference-time-limit"),
    (["solve", "D"], "--tau"),
    (["solve", "D"], "--time-limit-taus"),
    (["solve", "D"], "--repeats"),
    (["solve", "D"], "--max-steps"),
    (["solve", "D"], "--workers"),
    (["loop", "fig1"], "--stop"),
    (["loop", "fig1"], "--time-limit"),
    (["beyond"], "--time-limit"),
    (["beyond"], "--max-size"),
    (["dump", "fig1"], "--stop"),
    (["dump", "fig1"], "--every"),
    (["report", "D"], "--shift"),
    (["export", "D", "--format", "qps"], "--jobs"),
]

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(2**70), 2**70).map(str),
    st.sampled_from(["1e308", "-0", "nan", "inf", "-inf", "1e-320", "0x10", "", "1_000", "5e"]),
)


@FAST
@given(st.sampled_from(NUMERIC_OPTIONS), numbers)
def test_numeric_options_parse_or_are_one_line_naming_the_option(
    command: tuple[list[str], str], text: str
) -> None:
    """Every number is either in range (finite, > 0, not absurd) or refused up front."""
    from qpbench.cli.common import MAX_SECONDS

    head, option = command
    argv = [a if a != "D" else "dumps" for a in head] + [f"{option}={text}"]
    parser = app.build_parser()
    try:
        args = parser.parse_args(argv)
    except app._UsageError as exc:
        assert option in str(exc) and _one_line(str(exc)), str(exc)
        return
    value = getattr(args, option.lstrip("-").replace("-", "_"))
    assert np.isfinite(value) and 0 <= value <= max(MAX_SECONDS, 10**9), value
    if isinstance(value, float):
        assert value > 0 and value <= MAX_SECONDS
