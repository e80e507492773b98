"""qpbench: the RHC quadratic programs of a Panda arm as a QP-solver benchmark.

The package is layered; each subpackage imports only from the ones below it
(``tests/test_layers.py`` checks this)::

    cli        command line: parses arguments into configs, prints
    pipeline   ``qpbench all``: the stages below, in order
    report     Markdown report and figures
    bench      instance benchmark: worker processes, runner, results table
    export     QPS and .mat copies of the instances
    instances  instance files: format, writer, discovery, dump
    loop       closed loop: loop solver, simulation, metrics, comparison
    schemes    RHC QP (10), MAN (15), MVN (16), controllers
    model      robot, trajectory, scenario files
    sessions   persistent solver sessions and MPC warm starts
    solvers    RNN (14), DNN, KKT metrics, reference solver, settings levels
    cluster    Dask clusters for ``--cluster``: start or connect, submit, collect
"""

import os as _os

# The QPs here are small (n <= 84): multi-threaded BLAS only adds overhead, and on
# a loaded 2-core machine its spinning threads made a 210x210 eigvalsh 40x slower
# (456 ms vs 10 ms). Every solver is timed single-threaded; a user's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"


def register_solvers() -> list[str]:
    """Add ``"rnn"`` and ``"dnn"`` to qpsolvers' registry; return the names added.

    Then ``qpsolvers.solve_problem(problem, solver="rnn")`` works. (Imported on
    call, so that ``import qpbench`` stays light.)
    """
    from qpbench.solvers import register_solvers as register

    return register()


__all__ = ["__version__", "register_solvers"]
