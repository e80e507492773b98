"""qpbenchmark test set of qpbench instances exported as Maros-Meszaros ``.mat`` files.

Export a dump, then point qpbenchmark at the exported files::

    python -m qpbench.export results/dumps --format mat --out results/mat
    mkdir -p results
    QPBENCH_MAT_DIR=results/mat qpbenchmark --results-path results/qpbench_mat.csv \\
        problems/qpbench_mat.py run --author NAME
    QPBENCH_MAT_DIR=results/mat qpbenchmark problems/qpbench_mat.py list_problems

or ``python problems/qpbench_mat.py run`` (results go to
``results/qpbench_mat.parquet`` under the current folder). The folder is
``$QPBENCH_MAT_DIR`` if set, else ``exports/`` (the default of ``qpbench export
--out``); ``$QPBENCH_ONLY_SCENARIOS`` (comma-separated) restricts the scenarios.

The test set is laid out like qpsolvers' Maros-Meszaros one
(https://github.com/qpsolvers/maros_meszaros_qpbenchmark/blob/main/maros_meszaros.py):
a ``data_dir`` of ``.mat`` files holding ``P, q, A, l, u, n, m``, read by
:meth:`QpbenchMat.load_problem_from_mat_file`. Each
``<scenario>/step_NNNNN.mat`` becomes the problem ``<scenario>_step_NNNNN``,
with the same G, h, A, b (and no box bounds) as the ``.npz`` it came from,
so results compare with those of ``problems/qpbench_rhc.py``, whose tolerances
and solver settings (rnn and dnn included) this test set inherits.

Unlike the Maros-Meszaros set (``sparse_only``), this one lets dense solvers
run, so problems are yielded with dense matrices: qpbenchmark converts a
problem to sparse for sparse-only solvers, never the other way, and quadprog
refuses sparse matrices.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

from qpbenchmark import Problem
from qpbenchmark.benchmark import main

from qpbench.export.mat import read_mat

logger = logging.getLogger(__name__)

MAT_DIR_ENV = "QPBENCH_MAT_DIR"
DEFAULT_MAT_DIR = "exports"


def _rhc_test_set() -> ModuleType:
    """``problems/qpbench_rhc.py``, beside this file (imported by path)."""
    name = "qpbench_rhc"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name(f"{name}.py"))
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


_rhc = _rhc_test_set()


def mat_dir() -> Path:
    """The folder of exported ``.mat`` files this test set reads."""
    return Path(os.environ.get(MAT_DIR_ENV, DEFAULT_MAT_DIR))


def problem_name(relative: str) -> str:
    """``fig1/step_00012.mat`` → ``fig1_step_00012``."""
    return relative.removesuffix(".mat").replace("/", "_")


class QpbenchMat(_rhc.QpbenchRhc):
    """Receding-horizon control QPs of a Panda arm, from exported ``.mat`` files.

    Tolerances and solver settings (rnn and dnn included) are those of
    :class:`QpbenchRhc`; only where the problems come from differs.
    """

    data_dir: Path

    def __init__(self) -> None:
        """Read the folder from the environment."""
        super().__init__()
        self.data_dir = mat_dir()

    @property
    def description(self) -> str:
        """Test set description."""
        return (
            "QPs of a receding-horizon controller of a 7-joint Panda arm tracking "
            f"a path (qpbench instances exported to .mat in {self.data_dir})."
        )

    @property
    def title(self) -> str:
        """Report title."""
        return "qpbench receding-horizon control test set (.mat export)"

    def mat_files(self) -> list[Path]:
        """The ``.mat`` files of the folder, by scenario and step."""
        root = self.data_dir
        if not root.is_dir():
            logger.warning("folder %s does not exist", root)
            return []
        files = sorted(root.rglob("*.mat"))
        scenarios = os.environ.get("QPBENCH_ONLY_SCENARIOS")
        if scenarios:
            wanted = {s.strip() for s in scenarios.split(",")}
            files = [f for f in files if f.parent.name in wanted]
        return files

    def load_problem_from_mat_file(self, path: Path | str) -> Problem:
        """Load one ``.mat`` file (Maros-Meszaros layout) as a qpbenchmark problem.

        Parameters
        ----------
        path
            The file; its name relative to the folder gives the problem name.
        """
        path = Path(path)
        try:
            relative = path.relative_to(self.data_dir).as_posix()
        except ValueError:
            relative = path.name
        qp, _ = read_mat(path, dense=True)
        return Problem.from_qpsolvers(qp, problem_name(relative))

    def __iter__(self) -> Iterator[Problem]:
        """Yield the readable files as named problems (others skipped with a warning)."""
        for path in self.mat_files():
            try:
                yield self.load_problem_from_mat_file(path)
            except (OSError, ValueError, KeyError) as exc:
                logger.warning("skipping %s: %s", path, exc)


if __name__ == "__main__":
    results = Path.cwd() / "results"
    results.mkdir(parents=True, exist_ok=True)
    main(test_set_path=Path(__file__).resolve(), results_path=results / "qpbench_mat.parquet")
