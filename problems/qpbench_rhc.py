"""qpbenchmark test set of the qpbench RHC instances.

Run qpbenchmark's own benchmark on a qpbench dump directory::

    mkdir -p results
    QPBENCH_DUMP_DIR=results/dumps qpbenchmark --results-path results/qpbenchmark.csv \
        problems/qpbench_rhc.py run --author NAME
    QPBENCH_DUMP_DIR=results/dumps qpbenchmark problems/qpbench_rhc.py list_problems

(without ``--results-path`` qpbenchmark has nowhere to save; without ``--author`` its
report asks for a name on standard input).

or ``python problems/qpbench_rhc.py run`` (results then go to
``results/qpbench_rhc.parquet`` under the current folder). The dump directory is
``$QPBENCH_DUMP_DIR`` if set, else ``dumps/`` in the current directory (the
default of ``qpbench dump --out``). ``$QPBENCH_ONLY_SCENARIOS`` (comma-separated)
restricts the scenarios and ``$QPBENCH_MAX_STEPS`` the steps per scenario.

Each step file ``<scenario>/step_NNNNN.npz`` becomes a problem named
``<scenario>_step_NNNNN``. Files that fail qpbench's validation are skipped
with a warning. The tolerances follow qpbench's `reports/README.md`, which differs
from qpbenchmark's own default in one place: ``default`` is judged at 1e-3
(qpbenchmark judges it at 1). qpbenchmark applies its own solver settings
(``eps_abs``, relative tolerances at 0) at each level, as qpbench does, to every
solver it knows and qpsolvers has installed (for example highs and scs besides
qpbench's peers); this module adds qpbench's ``rnn`` and ``dnn`` to them.
qpbenchmark writes its results to ``--results-path`` and its Markdown report
beside it, named after the test set (``results/qpbench_rhc.md``).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from pathlib import Path

import qpbenchmark
from qpbenchmark import Problem, Tolerance
from qpbenchmark.benchmark import main
from qpbenchmark.solver_settings import SolverSettings

from qpbench.errors import InstanceError
from qpbench.instances import discovery
from qpbench.instances.format import read_instance
from qpbench.solvers import register_solvers
from qpbench.solvers.settings import LEVELS, SOLVERS

#: qpbench's own solvers, the paper's RNN (14) and the simplified dual network.
NEURAL_SOLVERS = ("rnn", "dnn")

# qpbenchmark runs only the solvers whose settings it knows; teach it ours, with
# the same tolerance options as `qpbench solve` (qpbench.solvers.settings).
register_solvers()
SolverSettings.IMPLEMENTED_SOLVERS.update(NEURAL_SOLVERS)

#: qpbenchmark's level names -> qpbench's.
LEVEL_NAMES = {
    "default": "default",
    "low_accuracy": "low",
    "mid_accuracy": "mid",
    "high_accuracy": "high",
}

logger = logging.getLogger(__name__)

DUMP_DIR_ENV = "QPBENCH_DUMP_DIR"
DEFAULT_DUMP_DIR = "dumps"
RUNTIME_LIMIT = 10.0  # s, per solve


def dump_dir() -> Path:
    """The dump directory this test set reads."""
    return Path(os.environ.get(DUMP_DIR_ENV, DEFAULT_DUMP_DIR))


def problem_name(instance: str) -> str:
    """``fig1/step_00012.npz`` → ``fig1_step_00012``."""
    return instance.removesuffix(".npz").replace("/", "_")


class QpbenchRhc(qpbenchmark.TestSet):
    """Receding-horizon control QPs of a Panda arm (qpbench dumps)."""

    #: Instance files this test set reads (``condensed``: the QP (10)).
    formulations: tuple[str, ...] = ("condensed",)

    @property
    def description(self) -> str:
        """Test set description."""
        return (
            "QPs of a receding-horizon controller of a 7-joint Panda arm tracking "
            f"a path (qpbench dumps from {dump_dir()})."
        )

    @property
    def title(self) -> str:
        """Report title."""
        return "qpbench receding-horizon control test set"

    @property
    def sparse_only(self) -> bool:
        """Dense QPs: every solver may run."""
        return False

    def define_tolerances(self, runtime: float = RUNTIME_LIMIT) -> None:
        """Tolerances of `reports/README.md` (``default`` judged at 1e-3)."""
        levels = {
            "default": 1e-3,
            "low_accuracy": 1e-3,
            "mid_accuracy": 1e-6,
            "high_accuracy": 1e-9,
        }
        self.tolerances = {
            name: Tolerance(primal=eps, dual=eps, gap=eps, runtime=runtime)
            for name, eps in levels.items()
        }

    def define_solver_settings(self) -> None:
        """qpbenchmark's settings, plus rnn and dnn at qpbench's settings levels."""
        super().define_solver_settings()
        for name, level in LEVEL_NAMES.items():
            settings = self.solver_settings[name]
            runtime = self.tolerances[name].runtime
            for solver in NEURAL_SOLVERS:
                for key, value in SOLVERS[solver].settings(LEVELS[level], runtime).items():
                    settings.set_param(solver, key, value)

    def instance_refs(self) -> list[discovery.InstanceRef]:
        """The step files this test set yields, filtered by the environment."""
        root = dump_dir()
        if not root.is_dir():
            logger.warning("dump directory %s does not exist", root)
            return []
        refs = discovery.discover(root, self.formulations)
        scenarios = os.environ.get("QPBENCH_ONLY_SCENARIOS")
        if scenarios:
            wanted = {s.strip() for s in scenarios.split(",")}
            refs = [r for r in refs if r.scenario in wanted]
        max_steps = os.environ.get("QPBENCH_MAX_STEPS")
        if max_steps:
            refs = [r for r in refs if r.step < int(max_steps)]
        return refs

    def __iter__(self) -> Iterator[Problem]:
        """Yield the valid instances as named qpbenchmark problems."""
        for ref in self.instance_refs():
            try:
                qp = read_instance(ref.path).problem
            except InstanceError as exc:
                logger.warning("skipping %s: %s", ref.name, exc.reason)
                continue
            yield Problem.from_qpsolvers(qp, problem_name(ref.name))


if __name__ == "__main__":
    results = Path.cwd() / "results"
    results.mkdir(parents=True, exist_ok=True)
    main(test_set_path=Path(__file__).resolve(), results_path=results / "qpbench_rhc.parquet")
