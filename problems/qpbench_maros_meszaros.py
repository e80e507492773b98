"""qpbenchmark test set of the dense Maros-Meszaros subset, rnn and dnn included.

The 62 problems of ``problems/maros_meszaros_dense/`` (see its README: the
dense subset of qpsolvers' maros_meszaros_qpbenchmark, n and constraints ≤
1000), read by qpbench's one loader (:mod:`qpbench.instances.dense_sets`),
with qpbench's tolerances and rnn/dnn settings (:class:`qpbench_rhc.QpbenchRhc`,
``default`` judged at 1e-3) and the iteration cap of dnn in ``qpbench beyond``
(:data:`qpbench.bench.beyond.ITERATION_CAPS`). Run::

    mkdir -p results
    qpbenchmark --results-path results/qpbench_maros_meszaros.csv \\
        problems/qpbench_maros_meszaros.py run --author NAME

(``$QPBENCH_MM_DIR`` points it at another folder of ``.mat`` files; the dense
filter is applied to it). ``qpbench beyond`` runs the same problems in its own
worker processes and writes the report's "Beyond RHC" section.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from pathlib import Path

from qpbench_rhc import LEVEL_NAMES, NEURAL_SOLVERS, QpbenchRhc
from qpbenchmark import Problem
from qpbenchmark.benchmark import main

from qpbench.bench.beyond import DEFAULT_TIME_LIMIT, ITERATION_CAPS
from qpbench.instances.dense_sets import DENSE_DIR, load_dense_set

logger = logging.getLogger(__name__)

DATA_DIR_ENV = "QPBENCH_MM_DIR"


def data_dir() -> Path:
    """The folder of ``.mat`` files this test set reads."""
    return Path(os.environ.get(DATA_DIR_ENV, DENSE_DIR))


class QpbenchMarosMeszaros(QpbenchRhc):
    """The dense subset of Maros-Meszaros, with qpbench's solvers and tolerances."""

    @property
    def description(self) -> str:
        """Test set description."""
        return (
            "Dense subset of the Maros-Meszaros test set (n and constraints ≤ 1000), "
            f"from {data_dir()}, with qpbench's neural solvers rnn and dnn."
        )

    @property
    def title(self) -> str:
        """Report title."""
        return "Maros-Meszaros dense subset (qpbench)"

    def define_tolerances(self, runtime: float = DEFAULT_TIME_LIMIT) -> None:
        """qpbench's tolerances with the runtime limit of ``qpbench beyond``."""
        super().define_tolerances(runtime)

    def define_solver_settings(self) -> None:
        """qpbench_rhc's settings, plus the iteration cap of dnn."""
        super().define_solver_settings()
        for name in LEVEL_NAMES:
            for solver in NEURAL_SOLVERS:
                for key, value in ITERATION_CAPS.get(solver, {}).items():
                    self.solver_settings[name].set_param(solver, key, value)

    def __iter__(self) -> Iterator[Problem]:
        """Yield the subset's problems, named after their files."""
        for name, qp in load_dense_set(data_dir()):
            yield Problem.from_qpsolvers(qp, name)


if __name__ == "__main__":
    results = Path.cwd() / "results"
    results.mkdir(parents=True, exist_ok=True)
    main(
        test_set_path=Path(__file__).resolve(),
        results_path=results / "qpbench_maros_meszaros.parquet",
    )
