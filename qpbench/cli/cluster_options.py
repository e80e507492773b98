"""``--cluster`` and ``--workers``, shared by ``solve``, ``loop``, ``all`` and ``sweep``."""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterator

from qpbench.cli.common import MAX_WORKERS, int_up_to


def add_cluster_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``--cluster`` and ``--workers`` to a subcommand's parser."""
    p.add_argument(
        "--cluster",
        metavar="CLUSTER",
        help=(
            "run on Dask: 'local' starts a local cluster of --workers processes, "
            "tcp://HOST:PORT connects to a running scheduler (dump folders must be "
            "at the same path on every worker); default: this process only"
        ),
    )
    p.add_argument(
        "--workers",
        type=int_up_to(MAX_WORKERS),
        metavar="K",
        help="worker processes of a local cluster (K > 1 without --cluster means local)",
    )


@contextlib.contextmanager
def cluster_session(args: argparse.Namespace, command: str) -> Iterator[str | None]:
    """Open the cluster that ``args`` ask for; yield its scheduler address (None: no cluster).

    Prints the dashboard address. A local cluster lives until the block ends,
    so every stage of ``qpbench all`` uses the same one.
    """
    from qpbench import cluster

    spec = cluster.resolve(args.cluster, args.workers)
    if spec is None:
        yield None
        return
    with cluster.open_cluster(spec, args.workers) as c:
        where = "local cluster" if c.local else "cluster"
        dashboard = c.dashboard or "none"
        print(
            f"qpbench {command}: {where} {c.address}, {c.n_workers} workers, dashboard {dashboard}",
            file=sys.stderr,
            flush=True,
        )
        yield c.address
