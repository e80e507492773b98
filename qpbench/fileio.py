"""Small file helpers: atomic writes with per-process temporary names, sha256."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import os
import time
from pathlib import Path


def temporary_name(path: Path) -> Path:
    """A temporary name beside ``path``, unique to this process.

    Two processes writing the same file at once each write their own
    temporary file; the last rename wins, and neither sees the other's
    half-written bytes.
    """
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename.

    Raises
    ------
    OSError
        With ``filename`` set to ``path`` (a full disk names the file it could
        not write); the temporary file is removed.
    """
    tmp = temporary_name(path)
    try:
        with tmp.open("wb") as handle:
            handle.write(data)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise with_filename(exc, path) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def with_filename(exc: OSError, path: Path | str) -> OSError:
    """``exc`` itself if it names a file, else a copy naming ``path``."""
    if exc.filename:
        return exc
    code = exc.errno if exc.errno is not None else errno.EIO
    return type(exc)(code, exc.strerror or str(exc), str(path))


def is_temporary(path: Path) -> bool:
    """Whether ``path`` is a temporary file of :func:`write_atomic` (of any process)."""
    return path.name.startswith(".") and path.name.endswith(".tmp")


#: First bytes of a zip archive (an ``.npz`` is one): a local file header or an empty archive.
ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")


def zip_problem(path: Path) -> str | None:
    """Why ``path`` cannot be an ``.npz`` file, or None if it starts like a zip archive.

    Checked before :func:`numpy.load`, which reads any other file as a pickled
    ``.npy`` and suggests ``allow_pickle=True``: advice that would run code
    from the file.
    """
    try:
        if not path.is_file():
            return "not a regular file, so not an .npz file" if path.exists() else "file not found"
        with path.open("rb") as handle:
            head = handle.read(4)
    except OSError as exc:
        return f"cannot be read: {exc.strerror or exc}"
    if head in ZIP_MAGIC:
        return None
    what = "it is empty" if not head else f"it starts with {head!r}"
    return f"not an .npz file (a zip archive): {what}"


def sha256_bytes(data: bytes) -> str:
    """sha256 (hex) of bytes."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path) -> str:
    """sha256 (hex) of a file's bytes."""
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


# --- one writer per output folder ----------------------------------------------

LOCK_FILE = ".lock"

#: Locks held by this process; a forked child closes its copies (see below).
_HELD: set[int] = set()
#: Lock file (resolved) → [descriptor, holders] of the shared locks this process
#: holds: a later :class:`FolderLock` on the same folder in this process joins it.
_BY_PATH: dict[str, list[int]] = {}


def _close_inherited_locks() -> None:
    # flock belongs to the open file description, which a fork shares: a child
    # that kept the descriptor would keep the folder locked after its parent died.
    for fd in list(_HELD):
        with contextlib.suppress(OSError):
            os.close(fd)
    _HELD.clear()
    _BY_PATH.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_close_inherited_locks)


class FolderBusyError(OSError):
    """Another live process holds the lock of an output folder.

    An :class:`OSError` (``EBUSY``, naming the lock file), so that the command
    line reports it in one line with exit status 2 like any unusable folder.

    Parameters
    ----------
    folder
        The output folder.
    holder
        What the lock file says about its holder (PID and command), or "".
    """

    def __init__(self, folder: Path, holder: str) -> None:
        who = holder or "another process"
        super().__init__(
            errno.EBUSY,
            f"{folder} is in use by {who}; wait for it to finish or choose another output folder",
            str(folder / LOCK_FILE),
        )
        self.folder = folder
        self.holder = holder


def _read_holder(fd: int, wait: float = 0.5) -> str:
    """The holder line of a lock file whose ``flock`` another process holds.

    The holder writes its line just after it takes the lock, so a file read in
    between is still empty: it is read again for up to ``wait`` seconds.
    """
    deadline = time.monotonic() + wait
    while True:
        holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip()
        if holder or time.monotonic() > deadline:
            return holder
        time.sleep(0.01)


class FolderLock:
    """An exclusive lock on an output folder: ``FOLDER/.lock``, held with ``flock``.

    The lock file holds the holder's PID and command. The kernel drops an
    ``flock`` when its holder dies, however it dies, so a stale lock file of a
    killed run never blocks the next one. A ``shared`` lock is re-entrant within
    its process: the command line holds one on a command's ``--out`` for the
    whole command, so that no other command writes there meanwhile, and the
    stores inside the command join it.

    Parameters
    ----------
    folder
        The folder (created).
    what
        The command taking it, written into the lock file (e.g. ``"qpbench solve"``).
    shared
        Let later locks of this process on the same folder join this one.

    Raises
    ------
    FolderBusyError
        If another process holds the lock.
    """

    def __init__(self, folder: Path | str, what: str = "qpbench", shared: bool = False) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / LOCK_FILE
        self._key = str(self.path.resolve())
        held = _BY_PATH.get(self._key)
        if held is not None:
            held[1] += 1
            self._fd: int | None = held[0]
            return
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise FolderBusyError(self.folder, holder) from None
        except BaseException:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"PID {os.getpid()} ({what})\n".encode(), 0)
        self._fd = fd
        _HELD.add(fd)
        if shared:
            _BY_PATH[self._key] = [fd, 1]

    def release(self) -> None:
        """Give the lock up (the lock file stays; it is harmless without its flock)."""
        if self._fd is not None:
            held = _BY_PATH.get(self._key)
            if held is not None and held[0] == self._fd and held[1] > 1:
                held[1] -= 1
                self._fd = None
                return
            if held is not None and held[0] == self._fd:
                _BY_PATH.pop(self._key, None)
            _HELD.discard(self._fd)
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, 0)
                fcntl.flock(self._fd, fcntl.LOCK_UN)  # also for copies a fork made
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
