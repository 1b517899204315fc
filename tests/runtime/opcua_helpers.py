"""Helpers of the runtime tests: a free port, a plant server in a background thread, the
``rnmpct`` command as a subprocess, and an independent OPC UA reader of the counter."""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

pytest.importorskip("asyncua")

from rnmpct_cli.runtime import PlantServer

ROOT = Path(__file__).resolve().parents[2]
ARTIFACT = ROOT / "artifacts" / "four_tank.h5"


def free_port() -> int:
    """A TCP port of 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ThreadServer:
    """A :class:`PlantServer` running in its own thread and event loop."""

    def __init__(self, server: PlantServer, *, deferred: bool = False) -> None:
        self.server = server
        self.built = threading.Event()
        """Set once the address space is built (the slow part)."""
        self.go = threading.Event()
        """Set it to start listening (set at once unless ``deferred``)."""
        if not deferred:
            self.go.set()
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, daemon=True)

    def _main(self) -> None:
        async def main() -> None:
            self._loop = asyncio.get_running_loop()
            self._stop = asyncio.Event()
            await self.server.build()
            self.built.set()
            await asyncio.to_thread(self.go.wait, 60)
            await self.server.listen()
            self._ready.set()
            try:
                await self.server.run(self._stop)
            finally:
                await self.server.stop()

        try:
            asyncio.run(main())
        except BaseException as exc:  # reported by close()
            self._error = exc
            self.built.set()
            self._ready.set()

    def __enter__(self) -> ThreadServer:
        self._thread.start()
        if self.go.is_set():
            self.listening()
        return self

    def listening(self) -> None:
        """Set :attr:`go` and wait until the server listens."""
        self.go.set()
        assert self._ready.wait(60), "server did not start"
        if self._error is not None:
            raise self._error

    def call(self, coro_fn, *args, **kw):
        """Run ``await coro_fn(*args, **kw)`` in the server's loop; its result."""
        fut = asyncio.run_coroutine_threadsafe(coro_fn(*args, **kw), self._loop)
        return fut.result(30)

    def __exit__(self, *exc) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(30)
        if self._error is not None:
            raise self._error


def rnmpct(*args: str, wait: bool = True, **kw) -> subprocess.Popen | subprocess.CompletedProcess:
    """``rnmpct ARGS`` as a subprocess (``python -m rnmpct_cli``)."""
    cmd = [sys.executable, "-m", "rnmpct_cli", *args]
    if wait:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT, **kw)
    return subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, **kw
    )


def wait_for_sample(url: str, at_least: int, polls: int = 3000) -> int:
    """Poll the plant's ``sample`` node with an independent client until it reaches
    ``at_least`` (returns it); a hang guard of ``polls`` reads or connection attempts
    (counted, not timed: a loaded machine only makes each poll later)."""
    from asyncua import Client

    async def main() -> int:
        left = polls
        while left > 0:
            left -= 1
            try:
                async with Client(url, timeout=2) as c:
                    ns = await c.get_namespace_index("urn:rnmpct:plant")
                    node = c.get_node(f"ns={ns};s=sample")
                    while left > 0:
                        left -= 1
                        k = int(await node.read_value())
                        if k >= at_least:
                            return k
                        await asyncio.sleep(0.02)
            except (TimeoutError, OSError):
                await asyncio.sleep(0.1)
        raise AssertionError(f"sample {at_least} not reached in {polls} polls")

    return asyncio.run(main())
