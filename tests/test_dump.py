"""Instance dumps: the documented layout, round trip, rebuild from metadata, validation."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from qpsolvers import Problem

from qpbench.errors import InstanceError
from qpbench.fileio import sha256_file
from qpbench.instances.dump import dump_scenario, parse_step_filter
from qpbench.instances.format import list_instances, read_instance
from qpbench.model.scenario import load_scenario
from qpbench.schemes.rhc import rebuild_from_metadata

META_SHAPES = {
    "k": (),
    "t": (),
    "tau": (),
    "N": (),
    "Nu": (),
    "theta": (7,),
    "u_prev": (7,),
    "theta_min": (7,),
    "theta_max": (7,),
    "dtheta_min": (7,),
    "dtheta_max": (7,),
    "ddtheta_min": (7,),
    "ddtheta_max": (7,),
}


@pytest.fixture(scope="module")
def dumped(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("dump")
    dump_scenario(load_scenario("fig1"), out, stop=0.3)
    return out / "fig1"


def test_layout(dumped):
    files = list_instances(dumped)
    assert [f.name for f in files] == [f"step_{k:05d}.npz" for k in range(30)]
    manifest = json.loads((dumped / "manifest.json").read_text())
    assert manifest["complete"] is True
    assert manifest["solver"] == "reference"
    assert manifest["scenario"]["name"] == "fig1"
    assert manifest["stop"] == 0.3
    assert {"numpy", "qpsolvers", "osqp"} <= set(manifest["versions"])
    listed = {f["name"]: f["sha256"] for f in manifest["files"]}
    assert listed == {f.name: sha256_file(f) for f in files}
    record = pd.read_csv(dumped / "trajectory.csv")
    assert len(record) == 30
    for col in ("t", "theta_0", "u_6", "ddtheta_3", "r_d_x", "f_z", "error", "status"):
        assert col in record
    assert {"fallback", "solve_time"} <= set(record.columns)


def test_every_file_loads_with_qpsolvers_and_matches_its_metadata(dumped):
    for path in list_instances(dumped):
        problem = Problem.load(str(path))
        assert problem.lb is None and problem.ub is None
        for key in ("P", "q", "G", "h", "A", "b"):
            assert getattr(problem, key).dtype == np.float64
        meta = read_instance(path).meta
        for key, shape in META_SHAPES.items():
            assert meta[key].shape == shape, key
        N, Nu = int(meta["N"]), int(meta["Nu"])
        assert meta["r_d"].shape == (N, 3)
        assert meta["Q_diag"].shape == (3 * N,)
        assert meta["R1_diag"].shape == (7 * Nu,)
        rebuilt = rebuild_from_metadata(meta)
        for key in ("P", "q", "G", "h", "A", "b"):
            np.testing.assert_allclose(
                getattr(rebuilt, key), getattr(problem, key), rtol=0, atol=1e-13
            )


def test_step_filter():
    keep = parse_step_filter(50, "195-215")
    kept = [k for k in range(1000) if keep(k)]
    assert kept[:5] == [0, 50, 100, 150, 195]
    assert 215 in kept and 216 not in kept and 250 in kept
    with pytest.raises(ValueError):
        parse_step_filter(0)
    with pytest.raises(ValueError):
        parse_step_filter(1, "abc")


# --- validation of broken files -------------------------------------------------


def rewrite(src: Path, dst: Path, **changes) -> Path:
    with np.load(src, allow_pickle=True) as data:
        arrays = {k: data[k] for k in data.files}
    for key, value in changes.items():
        if value is None:
            arrays.pop(key)
        else:
            arrays[key] = value
    np.savez(dst, **arrays)
    return dst


def good_file(dumped: Path) -> Path:
    return list_instances(dumped)[3]


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (lambda P, q: {"q": np.full_like(q, np.nan)}, "NaN"),
        (lambda P, q: {"P": np.where(np.eye(len(q)) > 0, np.inf, P)}, "inf"),
        (lambda P, q: {"P": P[:-1]}, "shape"),
        (lambda P, q: {"P": P + np.triu(np.ones_like(P), 1)}, "not symmetric"),
        (lambda P, q: {"h": None}, "missing"),
        (lambda P, q: {"G": np.ones((4, 5))}, "shape"),
    ],
)
def test_invalid_files_are_named_with_the_reason(dumped, tmp_path, change, reason):
    src = good_file(dumped)
    with np.load(src) as data:
        P, q = data["P"], data["q"]
    bad = rewrite(src, tmp_path / "bad.npz", **change(P, q))
    with pytest.raises(InstanceError, match=reason) as info:
        read_instance(bad)
    assert info.value.path == bad


def test_truncated_and_garbage_files_are_rejected(dumped, tmp_path):
    data = good_file(dumped).read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(data[: len(data) // 2])
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    for path in (truncated, garbage, tmp_path / "absent.npz"):
        with pytest.raises(InstanceError):
            read_instance(path)


def test_corrupted_member_is_rejected(dumped, tmp_path):
    data = bytearray(good_file(dumped).read_bytes())
    with zipfile.ZipFile(good_file(dumped)) as archive:
        info = archive.getinfo("q.npy")
    start = info.header_offset + 30 + len(info.filename) + 100
    data[start : start + 8] = b"\xff" * 8  # inside q's payload: CRC fails
    bad = tmp_path / "crc.npz"
    bad.write_bytes(bytes(data))
    with pytest.raises(InstanceError, match="corrupt"):
        read_instance(bad)


@pytest.mark.slow
def test_interrupted_dump_keeps_its_files_and_an_index(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    cmd = [sys.executable, "-m", "qpbench", "dump", "experiment", "--out", str(tmp_path)]
    # A suite started in the background (``tox &``) inherits SIGINT ignored, and so would
    # the dump: give it the default disposition, as a terminal gives a foreground job.
    proc = subprocess.Popen(
        [*cmd, "--no-progress"],
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    folder = tmp_path / "experiment"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(folder.glob("step_*.npz"))) < 50:
        time.sleep(0.2)
    assert proc.poll() is None, "the dump ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["complete"] is False
    listed = {f["name"]: f["sha256"] for f in manifest["files"]}
    assert len(listed) >= 50
    for name, digest in listed.items():
        assert sha256_file(folder / name) == digest
        read_instance(folder / name)  # complete, valid files only
    assert not list(folder.glob("*.tmp"))
