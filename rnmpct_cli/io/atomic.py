"""Atomic file writes: a file is either the old one or the complete new one, never half.

A writer fills a temporary file in the target's directory; only when it is complete does
:func:`os.replace` (atomic on POSIX within one file system) put it in place. On any error
the temporary file is removed and the target is left as it was.
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

try:  # POSIX; elsewhere outputs are not locked (documented in output_lock)
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]


def _umask() -> int:
    """The process umask (read without changing it where /proc tells it)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # elsewhere: set and restore at once
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path``.

    Parameters
    ----------
    path : path-like
        The file to (re)write. Its directory is created if missing.

    Notes
    -----
    The temporary file is ``.NAME.PID.XXXX.tmp``; temporaries of ``path`` left by a process
    that no longer runs (killed during a write) are removed first
    (:func:`remove_stale_temporaries`).

    Yields
    ------
    pathlib.Path
        The temporary file to write (it exists, empty). On normal exit it gets the
        permissions a new file would get (``0o666 & ~umask``) and replaces ``path``; if the
        block raises, it is deleted and the exception propagates.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(target)
    fd, name = tempfile.mkstemp(
        prefix=f".{target.name}.{os.getpid()}.", suffix=".tmp", dir=target.parent
    )
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def lock_path(path: str | os.PathLike[str]) -> Path:
    """The lock file of an output: ``.NAME.lock`` beside it.

    Parameters
    ----------
    path : path-like
        The output file.

    Returns
    -------
    pathlib.Path
    """
    target = Path(path)
    return target.parent / f".{target.name}.lock"


def _holder(fd: int) -> str:
    """The PID written in an open lock file (``"?"`` when unreadable or empty)."""
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return "?"
    return text if text.isdigit() else "?"


@contextlib.contextmanager
def output_lock(
    path: str | os.PathLike[str],
    max_waits: int | None = None,
    notify: Callable[[str], None] | None = None,
    option: str = "--output",
) -> Iterator[None]:
    """Hold the exclusive lock of an output while a command reads, computes and writes it.

    Two processes writing one output (two ``rnmpct design all -o X``) are serialised: the
    lock is :func:`fcntl.flock` on the sidecar ``.NAME.lock`` (:func:`lock_path`), which
    holds the holder's PID. A writer that finds the lock held waits until it is released
    (after one line through ``notify``), for at most ``max_waits`` other writers in turn,
    then fails; ``max_waits = 0`` fails at once. The policy counts writers, never seconds:
    no outcome depends on elapsed time. The lock file is removed on release; one left by a
    killed holder (the kernel drops its lock) is taken over and removed by the next writer.
    Without ``fcntl`` (not POSIX) nothing is locked.

    Parameters
    ----------
    path : path-like
        The output file (its directory is created if missing).
    max_waits : int or None
        How many other writers to wait for, one after the other, before failing; None:
        any number (wait until the output is free).
    notify : callable or None
        Called with one line when the writer has to wait (once).
    option : str
        Names the output in the message.

    Yields
    ------
    None
        While the lock is held.

    Raises
    ------
    OutputError
        When the lock is held and ``max_waits`` other writers were waited for already.
    """
    if fcntl is None:  # pragma: no cover - Windows
        yield
        return
    from ..errors import OutputError

    target = Path(path)
    lock = lock_path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    waits = 0
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666 & ~_umask())
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pid = _holder(fd)
                if max_waits is not None and waits >= max_waits:
                    after = f" after waiting for {waits} other writer(s)" if waits else ""
                    raise OutputError(
                        f"{option}: {target} is being written by another process (pid {pid})"
                        f"{after}; rerun when it is done, or raise --max-waits"
                    ) from None
                if notify is not None and waits == 0:
                    notify(f"waiting for pid {pid}, which is writing {target} ...")
                waits += 1
                fcntl.flock(fd, fcntl.LOCK_EX)
            try:  # the file may have been removed (released) while we waited: retry
                same = os.stat(lock).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
        except BaseException:
            os.close(fd)
            raise
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode("ascii"), 0)
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(lock)
        os.close(fd)  # releases the lock


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def remove_stale_temporaries(path: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporary files of ``path`` whose writing process no longer runs.

    A write killed with SIGKILL cannot clean up its ``.NAME.PID.XXXX.tmp``; the next atomic
    write to the same path removes it. A temporary whose PID is alive (a concurrent writer,
    or a reused PID) is left alone.

    Parameters
    ----------
    path : path-like
        The target file.

    Returns
    -------
    list of pathlib.Path
        The files removed.
    """
    target = Path(path)
    prefix = f".{target.name}."
    removed = []
    for tmp in target.parent.glob(f"{glob.escape(prefix)}*.tmp"):
        pid_text = tmp.name[len(prefix) :].split(".", 1)[0]
        if not pid_text.isdigit() or _alive(int(pid_text)):
            continue
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
            removed.append(tmp)
    return removed


def file_sha256(path: str | os.PathLike[str]) -> str:
    """The sha256 hex digest of a file's bytes (read in 1 MiB chunks).

    Parameters
    ----------
    path : path-like
        The file.

    Returns
    -------
    str
        64 hex digits.
    """
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def check_output(
    path: str | os.PathLike[str],
    option: str,
    *,
    directory: bool = False,
    create_parents: bool = False,
    not_same_as: tuple[str | os.PathLike[str], ...] = (),
) -> None:
    """Refuse, before any work, an output path that cannot be written.

    Parameters
    ----------
    path : path-like
        The output: a file (or, with ``directory``, a folder to create or fill).
    option : str
        Names the path in the message (e.g. ``"--report"``).
    directory : bool
        The output is a folder: it may be missing (it is created) but not a file.
    create_parents : bool
        Missing parent directories will be created (as :func:`atomic_path` does); else
        the parent must exist (a missing folder output itself is always allowed).
    not_same_as : tuple of path-like
        Inputs the output must not overwrite (e.g. the artifact).

    Raises
    ------
    OutputError
        When the path is a directory (a file output), a file (a folder output) or not a
        regular file, lies under a file or in a missing directory, its nearest existing
        directory is not writable, or it is one of ``not_same_as``.
    """
    from ..errors import OutputError

    target = Path(path)
    if target.exists():
        if directory and not target.is_dir():
            raise OutputError(f"{option}: {target} exists and is not a directory")
        if not directory and target.is_dir():
            raise OutputError(f"{option}: {target} is a directory")
        if not directory and not target.is_file():
            raise OutputError(f"{option}: {target} is not a regular file")
    resolved = target.resolve()
    for other in not_same_as:
        if Path(other).exists() and Path(other).resolve() == resolved:
            raise OutputError(f"{option}: {target} is an input of this command")
    base = target if directory and target.exists() else target.parent
    ancestor = next((p for p in (base, *base.parents) if p.exists()), Path("."))
    if not ancestor.is_dir():
        raise OutputError(f"{option}: {target}: {ancestor} is not a directory")
    if ancestor != base and not create_parents:
        raise OutputError(f"{option}: {target}: directory {base} does not exist")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputError(f"{option}: {target}: directory {ancestor} is not writable")
