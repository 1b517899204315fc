"""Atomic writes: the target is the old file or the complete new one, never a half."""

from __future__ import annotations

import hashlib
import os

import pytest

from rnmpct_cli.io import atomic_path, file_sha256


def test_success_replaces_the_target_with_umask_permissions(tmp_path) -> None:
    target = tmp_path / "sub" / "out.bin"
    old = os.umask(0o027)
    try:
        with atomic_path(target) as tmp:
            assert tmp.parent == target.parent and tmp != target
            tmp.write_bytes(b"new")
            assert not target.exists()  # nothing visible before the block ends
    finally:
        os.umask(old)
    assert target.read_bytes() == b"new"
    assert target.stat().st_mode & 0o777 == 0o640
    assert list(target.parent.iterdir()) == [target]


def test_failure_keeps_the_old_file_and_leaves_no_temporary(tmp_path) -> None:
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("writer died")
    assert target.read_bytes() == b"old"
    assert list(tmp_path.iterdir()) == [target]


def test_file_sha256_matches_hashlib(tmp_path) -> None:
    data = os.urandom(3 << 20)  # several 1 MiB chunks
    f = tmp_path / "blob"
    f.write_bytes(data)
    assert file_sha256(f) == hashlib.sha256(data).hexdigest()


def test_check_output_refuses_unwritable_paths_before_any_work(tmp_path) -> None:
    from rnmpct_cli.errors import OutputError
    from rnmpct_cli.io import check_output

    a_file = tmp_path / "f.txt"
    a_file.write_text("x")
    (tmp_path / "d").mkdir()
    check_output(tmp_path / "new.h5", "-o")  # fine: a new file in an existing directory
    check_output(a_file, "-o")  # fine: overwritten atomically
    check_output(tmp_path / "new" / "x.h5", "-o", create_parents=True)
    check_output(tmp_path / "plots", "--plots", directory=True)  # created later
    cases = [
        (tmp_path / "d", {}, "is a directory"),
        (a_file / "x.h5", {}, "is not a directory"),
        (a_file / "x.h5", {"create_parents": True}, "is not a directory"),
        (tmp_path / "nodir" / "x.md", {}, "does not exist"),
        (a_file, {"directory": True}, "is not a directory"),
        (tmp_path / "nodir" / "plots", {"directory": True}, "does not exist"),
        (a_file, {"not_same_as": (a_file,)}, "an input"),
    ]
    for path, kw, fragment in cases:
        with pytest.raises(OutputError, match=fragment):
            check_output(path, "-o", **kw)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "f.txt"]


def test_temporaries_of_dead_writers_are_removed_by_the_next_write(tmp_path) -> None:
    """A write killed with SIGKILL leaves .NAME.PID.XXXX.tmp; the next atomic write of the
    same file removes it, but not one of a live process, nor one of another file."""
    import os
    import subprocess
    import sys

    from rnmpct_cli.io.atomic import atomic_path

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], check=True,
                          capture_output=True, text=True)  # fmt: skip
    dead_pid = int(dead.stdout)
    stale = tmp_path / f".out.h5.{dead_pid}.abc123.tmp"
    live = tmp_path / f".out.h5.{os.getpid()}.def456.tmp"
    other = tmp_path / f".other.h5.{dead_pid}.ghi789.tmp"
    for f in (stale, live, other):
        f.write_text("partial")
    with atomic_path(tmp_path / "out.h5") as tmp:
        assert tmp.name.startswith(f".out.h5.{os.getpid()}.")
        tmp.write_text("complete")
    assert (tmp_path / "out.h5").read_text() == "complete"
    assert not stale.exists() and live.exists() and other.exists()


# ------------------------------------------------------------------ the output lock


def _hold(target, conn) -> None:
    from rnmpct_cli.io.atomic import output_lock

    with output_lock(target):
        conn.send("held")
        conn.recv()  # hold until told


class _Holder:
    """Another process holding the lock of ``target`` until :meth:`release` (forked: the
    package is imported already)."""

    def __init__(self, target) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("fork")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_hold, args=(target, child))
        self.proc.start()
        self.pid = self.proc.pid
        assert self.conn.recv() == "held"

    def release(self) -> int:
        self.conn.send("go")
        self.proc.join()
        return self.proc.exitcode


def _holder(target) -> _Holder:
    return _Holder(target)


def test_a_second_writer_fails_at_once_with_no_waits(tmp_path) -> None:
    from rnmpct_cli.errors import OutputError
    from rnmpct_cli.io.atomic import lock_path, output_lock

    target = tmp_path / "out.h5"
    proc = _holder(target)
    try:
        assert lock_path(target).read_text() == str(proc.pid)
        with pytest.raises(OutputError, match=rf"another process \(pid {proc.pid}\)"):
            with output_lock(target, max_waits=0):
                pytest.fail("took a lock another process holds")
    finally:
        assert proc.release() == 0
    assert not lock_path(target).exists()  # released and removed
    with output_lock(target, max_waits=0):  # free now
        assert lock_path(target).read_text() == str(os.getpid())
    assert list(tmp_path.iterdir()) == []


def test_a_second_writer_waits_after_one_message(tmp_path) -> None:
    import threading

    from rnmpct_cli.io.atomic import output_lock

    target = tmp_path / "out.h5"
    proc = _holder(target)
    said: list[str] = []
    got = threading.Event()

    def second() -> None:
        with output_lock(target, notify=said.append):
            got.set()

    th = threading.Thread(target=second)
    th.start()
    try:
        # the waiter announces itself, then blocks: it cannot hold the lock while the
        # first writer does (the holder only lets go when told below)
        while not said:
            th.join(0.05)
        assert not got.is_set()
    finally:
        proc.release()
    th.join()
    assert got.is_set()
    assert len(said) == 1 and str(proc.pid) in said[0] and str(target) in said[0]


def test_a_lock_file_of_a_killed_holder_is_taken_over_and_removed(tmp_path) -> None:
    import signal

    from rnmpct_cli.io.atomic import lock_path, output_lock

    target = tmp_path / "out.h5"
    proc = _holder(target)
    os.kill(proc.pid, signal.SIGKILL)
    proc.proc.join()
    assert lock_path(target).exists()  # left behind, but no longer locked
    with output_lock(target, max_waits=0):
        pass
    assert list(tmp_path.iterdir()) == []


def test_a_writer_with_one_wait_allowed_gets_the_lock_after_one_writer(tmp_path) -> None:
    import threading

    from rnmpct_cli.io.atomic import lock_path, output_lock

    target = tmp_path / "out.h5"
    first = _holder(target)
    said: list[str] = []
    held: list[str] = []

    def second() -> None:
        with output_lock(target, max_waits=1, notify=said.append):
            held.append(lock_path(target).read_text())

    th = threading.Thread(target=second)
    th.start()
    while not said:
        th.join(0.05)
    assert not held  # waiting: the first writer still holds it
    assert first.release() == 0
    th.join()
    assert held == [str(os.getpid())] and len(said) == 1
    assert list(tmp_path.iterdir()) == []
