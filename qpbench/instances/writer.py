"""Writing instance files: one at a time, or in a helper process beside the loop."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import logging
import multiprocessing
import signal
from collections.abc import Callable, Iterator
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
from qpsolvers import Problem

from qpbench.fileio import sha256_bytes, write_atomic
from qpbench.instances.format import QP_KEYS, step_filename
from qpbench.instances.npz_bytes import MemberCache, instance_bytes
from qpbench.procs import close_fds, die_with_parent

logger = logging.getLogger(__name__)


def write_instance(
    path: Path,
    problem: Problem,
    meta: dict[str, np.ndarray],
    cache: MemberCache | None = None,
) -> str:
    """Write one instance file; return its sha256 (hex)."""
    data = instance_bytes(problem, meta, cache)
    write_atomic(path, data)
    return sha256_bytes(data)


#: A second file written per step, in the writer process: ``(folder, k, meta) ->``
#: its manifest entry, or None (e.g. the sparse form (9) of an RHC step).
AlsoWrite = Callable[[Path, int, dict[str, np.ndarray]], dict[str, Any] | None]


def _writer_process(
    inbox: Connection,
    outbox: Connection,
    folder: Path,
    also: AlsoWrite | None = None,
    parent_ends: tuple[Connection, ...] = (),
) -> None:
    """Child process of :class:`InstanceWriter`: write what arrives, acknowledge each.

    The child closes the parent's ends of both pipes (inherited through the
    fork), so that it sees end-of-file as soon as the parent is gone, and dies
    with the parent in any case (:func:`qpbench.procs.die_with_parent`).
    """
    die_with_parent()  # ignores SIGINT and SIGTERM: the parent decides when to stop
    close_fds(*parent_ends)
    cache = MemberCache()
    G: np.ndarray | None = None
    while True:
        try:
            message = inbox.recv()
        except EOFError:  # the parent is gone: what was written stays written
            return
        except Exception as exc:  # a garbled message: stop; the parent sees end-of-file
            logger.error("instance writer: unreadable message (%s); stopping", exc)
            return
        if message is None:
            with contextlib.suppress(OSError):  # the parent may be gone already
                outbox.send(None)
            return
        k, arrays, meta = message
        if not arrays.pop("G_same"):
            G = arrays.pop("G")
        problem = Problem(G=G, **arrays)
        name = step_filename(k)
        try:
            digest = write_instance(folder / name, problem, meta, cache)
        except OSError as exc:
            outbox.send((k, name, "", (exc.errno, exc.strerror or str(exc), exc.filename), None))
            continue
        except Exception as exc:  # a bug, not the disk: still one line in the parent
            reason = f"cannot serialise ({type(exc).__name__}: {exc})"
            outbox.send((k, name, "", (errno.EIO, reason, str(folder / name)), None))
            continue
        extra = None
        try:
            extra = also(folder, k, meta) if also is not None else None
        except (OSError, ValueError) as exc:  # the step's own file is written all the same
            logger.error("could not write the second file of step %d: %s", k, exc)
        outbox.send((k, name, digest, None, extra))


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back until the block ends (then their handlers run)."""
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    except (AttributeError, OSError, ValueError):
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


#: Longest wait for one answer of the writer process [s] (a file takes milliseconds).
ANSWER_TIMEOUT = 60.0

#: Size asked for the pipe to the writer process [bytes] (Linux' default maximum).
PIPE_BYTES = 1 << 20


class InstanceWriter:
    """Writes instance files in a helper process while the loop runs.

    Serialising a step costs about as much as solving it (a 50 KB ``.npz`` of
    26 members for ``experiment``), and a writer thread would fight the solver
    for the GIL; a second process runs beside the loop on the other core. Only
    what changed is sent: the RHC QP's G is the same array at every step.

    Parameters
    ----------
    folder
        Target folder (created).
    max_pending
        Files queued before :meth:`submit` waits for the writer.
    also
        A second file to write per step in the writer process (its entries are
        in :attr:`extra_files`).
    """

    def __init__(self, folder: Path, max_pending: int = 64, also: AlsoWrite | None = None) -> None:
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        context = multiprocessing.get_context("fork")
        inbox, self._send = context.Pipe(duplex=False)
        self._recv, outbox = context.Pipe(duplex=False)
        try:  # room for ~16 experiment steps, so that a send does not wait for the writer
            fcntl.fcntl(self._send.fileno(), fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        except (OSError, AttributeError):
            logger.debug("could not enlarge the dump pipe")
        self._proc = context.Process(
            target=_writer_process,
            args=(inbox, outbox, folder, also, (self._send, self._recv)),
            name="qpbench-dump",
            daemon=True,
        )
        self._proc.start()
        inbox.close()
        outbox.close()
        self._max_pending = max_pending
        self._pending = 0
        #: The first write error, if any (raised by :meth:`submit`).
        self.error: OSError | None = None
        self._files: list[dict[str, Any]] = []
        #: Manifest entries of the ``also`` files written so far.
        self.extra_files: list[dict[str, Any]] = []
        self._last_G: np.ndarray | None = None

    def _collect(self, wait: bool) -> None:
        while self._pending and (wait or self._recv.poll()):
            if not self._recv.poll(ANSWER_TIMEOUT):  # never wait forever on a stuck child
                raise OSError(f"the instance writer did not answer within {ANSWER_TIMEOUT:g} s")
            # Received and counted at once: a signal held back during the receive is
            # handled when the block ends, and its KeyboardInterrupt must not fall
            # between the receive and the count (close() would then wait for an
            # answer already taken, ANSWER_TIMEOUT long), nor in mid-answer.
            with _signals_deferred():
                self._take_answer()
            wait = wait and self._pending >= self._max_pending

    def _take_answer(self) -> None:
        """Receive one answer of the writer and record it (signals held back by the caller)."""
        try:
            k, name, digest, error, extra = self._recv.recv()
        except EOFError as exc:
            self._proc.join(timeout=5)
            code = self._proc.exitcode
            raise OSError(f"the instance writer process died (exit code {code})") from exc
        self._pending -= 1
        if error:  # a full disk, say: stop the dump, naming the file
            code, reason, filename = error
            self.error = OSError(code, reason, filename or str(self.folder / name))
            raise self.error
        self._files.append({"name": name, "k": k, "sha256": digest})
        if extra is not None:
            self.extra_files.append(extra)

    def submit(self, k: int, problem: Problem, meta: dict[str, np.ndarray]) -> None:
        """Queue step ``k``'s instance for writing."""
        arrays: dict[str, Any] = {key: getattr(problem, key) for key in QP_KEYS if key != "G"}
        same = problem.G is not None and problem.G is self._last_G
        arrays["G_same"] = same
        if not same:
            arrays["G"] = problem.G
        # Sent and counted at once: a Ctrl-C in mid-message would garble the stream,
        # and one between the send and the count would leave an answer unexpected.
        with _signals_deferred():
            self._send.send((k, arrays, meta))
            self._last_G = problem.G
            self._pending += 1
        self._collect(wait=self._pending >= self._max_pending)

    def written(self) -> list[dict[str, Any]]:
        """``[{name, k, sha256}]`` of the files finished so far (does not wait)."""
        self._collect(wait=False)
        return list(self._files)

    def close(self) -> list[dict[str, Any]]:
        """Wait for every queued file; return ``[{name, k, sha256}]`` of those written.

        Files queued after a write error are still waited for; those that
        could not be written are not listed.
        """
        try:
            while self._pending:
                try:
                    self._collect(wait=True)
                except OSError as exc:
                    if exc is not self.error:
                        raise
            self._send.send(None)
            while True:  # the answer to None comes last
                if not self._recv.poll(ANSWER_TIMEOUT):
                    raise OSError(f"the instance writer did not stop within {ANSWER_TIMEOUT:g} s")
                if self._recv.recv() is None:
                    break
                logger.debug("instance writer: an answer past the count")
        except (OSError, EOFError) as exc:
            logger.error("instance writer: %s", exc)
        finally:
            self._send.close()
            self._recv.close()
            self._proc.join(timeout=30)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(timeout=5)
        return sorted(self._files, key=lambda f: f["k"])
