"""Where the batched evaluations of the offline tools run: in this process (the default) or
on a dask.distributed cluster.

The branch and bound of the terminal certificate (:mod:`rnmpct_cli.certify.terminal`) and
the Lipschitz sampling (:mod:`rnmpct_cli.design.lipschitz`) cut their work into
independent pieces (spans of boxes, spans of sample points, single outputs) and hand them
to an :class:`Executor` with one function ``fn(obj, item)``. Every decision (which box to
bisect, when to stop, which maximum wins) stays with the caller; the executor only returns
``[fn(obj, item) for item in items]``, in the order of ``items``. Because each piece is
computed on its own from the same inputs, the results do not depend on where the pieces
ran, nor on how the work was cut.

``obj`` is the heavy, unpicklable object the pieces need (CasADi functions and their interval
tapes). In this process it is passed as it is. A worker of a cluster builds its own from a
:class:`Recipe`: a small picklable description (the spec, the gain) whose
:meth:`Recipe.build` makes the object anew, once per worker process (cached by
:attr:`Recipe.key`).

Before a worker builds anything it checks that it would compute what the client computes:
its :func:`environment` (Python, the package and the libraries the results depend on, the
compiled interval interpreter) must equal the client's, and the :func:`content_digest` of
the recipe as the worker reads it (field by field, through the worker's own classes) must
equal the digest the client wrote. Otherwise the piece fails with a
:class:`~rnmpct_cli.errors.WorkerMismatchError` that names the difference, raised in the
client (one line, exit code 2 from the CLI).
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import functools
import hashlib
import importlib.metadata
import pickle
import platform
import socket
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar, runtime_checkable

import numpy as np

from ._version import __version__
from .errors import MissingDependencyError, SchedulerError, WorkerMismatch, WorkerMismatchError

T = TypeVar("T")
A = TypeVar("A")
R = TypeVar("R")
T_co = TypeVar("T_co", covariant=True)

#: Fewest items of a piece worth sending to a worker on its own (:meth:`DaskExecutor.pieces`):
#: the interval tapes cost a fixed time per call and instruction, so small pieces waste more
#: than they spread. Never changes a result.
MIN_PIECE = 1024

__all__ = [
    "MIN_PIECE",
    "DaskExecutor",
    "Executor",
    "LocalExecutor",
    "Recipe",
    "connect_scheduler",
    "content_digest",
    "environment",
    "fingerprint",
    "open_executor",
]

#: The distributions whose versions the results depend on (:func:`environment`).
PACKAGES = ("numpy", "scipy", "casadi")


@runtime_checkable
class Recipe(Protocol[T_co]):
    """A picklable description of the object the pieces of a batch need on a worker."""

    @property
    def key(self) -> str:
        """Equal for recipes that build equal objects (a hash of their inputs)."""
        ...

    def build(self) -> T_co:
        """Build the object (on a worker; once per worker process and key)."""
        ...


@runtime_checkable
class Executor(Protocol):
    """Runs ``fn(obj, item)`` for each item of a batch and returns the results in order."""

    @property
    def remote(self) -> bool:
        """Whether the pieces run in other processes (then they need a :class:`Recipe`)."""
        ...

    def pieces(self, n: int) -> int:
        """Into how many pieces a caller should cut a batch of ``n`` items (at least 1;
        never changes a result).

        Parameters
        ----------
        n : int
            Items of the batch.

        Returns
        -------
        int
        """
        ...

    def map(
        self,
        fn: Callable[[Any, A], R],
        obj: Any,
        recipe: Recipe[Any] | None,
        items: Sequence[A],
    ) -> list[R]:
        """``[fn(obj, item) for item in items]``, in order.

        Parameters
        ----------
        fn : callable
            A module-level function (pickled by reference to a worker).
        obj : object
            The object of this process, used when the pieces run here.
        recipe : Recipe or None
            Builds the equivalent object on a worker; needed when :attr:`remote`.
        items : sequence
            The pieces (picklable when :attr:`remote`).

        Returns
        -------
        list
            One result per item, in the order of ``items``.
        """
        ...


def fingerprint(*parts: Any) -> str:
    """SHA-256 of the pickled ``parts``: the :attr:`Recipe.key` of a recipe made of them.

    Parameters
    ----------
    *parts : object
        Picklable inputs of a recipe.

    Returns
    -------
    str
        64 hexadecimal digits.
    """
    return hashlib.sha256(pickle.dumps(parts, protocol=4)).hexdigest()


@functools.cache
def environment() -> tuple[tuple[str, str], ...]:
    """What the results of a piece depend on besides its inputs, as ``(name, version)``
    pairs: the Python implementation and version, this package, :data:`PACKAGES`, and
    whether the compiled interval and affine interpreters run here (with their
    library-function rules) (cached per process).

    Returns
    -------
    tuple of (str, str)
    """
    from .certify.native import libm_rules_ok, native_library
    from .certify.native_affine import affine_libm_ok, affine_library

    pairs = [
        ("python", f"{platform.python_implementation()} {platform.python_version()}"),
        ("rnmpct", __version__),
    ]
    for name in PACKAGES:
        try:
            pairs.append((name, importlib.metadata.version(name)))
        except importlib.metadata.PackageNotFoundError:  # pragma: no cover - environment
            pairs.append((name, "absent"))
    native = native_library() is not None
    pairs.append(("native interval interpreter", "yes" if native else "no"))
    pairs.append(("native library-function rules", "yes" if native and libm_rules_ok() else "no"))
    aff = affine_library() is not None
    pairs.append(("native affine interpreter", "yes" if aff else "no"))
    aff_libm = aff and affine_libm_ok()
    pairs.append(("native affine library-function rules", "yes" if aff_libm else "no"))
    return tuple(pairs)


def _feed(h: Any, obj: Any) -> None:
    """Hash ``obj`` into ``h``, tagged by kind (see :func:`content_digest`)."""

    def tag(kind: str, text: str = "") -> None:
        h.update(f"{kind}:{len(text)}:{text};".encode())

    if obj is None or isinstance(obj, bool | int | str):
        tag(type(obj).__name__, repr(obj))
    elif isinstance(obj, float):
        tag("float", obj.hex())
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        tag("ndarray", f"{a.dtype.str}{a.shape}")
        h.update(a.tobytes())
    elif isinstance(obj, np.generic):
        _feed(h, obj.item())
    elif isinstance(obj, enum.Enum):
        tag("enum", f"{type(obj).__qualname__}.{obj.name}")
        _feed(h, obj.value)
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        flds = dataclasses.fields(obj)
        tag("dataclass", f"{type(obj).__qualname__}[{len(flds)}]")
        for f in flds:
            tag("field", f.name)
            _feed(h, getattr(obj, f.name))
    elif isinstance(obj, Mapping):
        tag("mapping", str(len(obj)))
        for k in sorted(obj, key=repr):
            _feed(h, k)
            _feed(h, obj[k])
    elif isinstance(obj, tuple | list):
        tag(type(obj).__name__, str(len(obj)))
        for v in obj:
            _feed(h, v)
    else:
        raise TypeError(f"content_digest: cannot hash a {type(obj).__qualname__}")


def content_digest(obj: Any) -> str:
    """SHA-256 of the content of ``obj`` read through its classes: dataclasses field by
    field (by the fields their class declares), numpy arrays by dtype, shape and bytes,
    floats by their exact hexadecimal form, mappings by sorted key, enums by class and
    member. Unlike :func:`fingerprint` (the bytes of a pickle, which another definition
    of a class unpickles without complaint), a process whose classes declare other fields
    or members reads another digest (or fails to read one).

    Parameters
    ----------
    obj : object
        Made of dataclasses, numpy arrays and scalars, enums, mappings, tuples, lists,
        strings, numbers and None.

    Returns
    -------
    str
        64 hexadecimal digits.

    Raises
    ------
    TypeError
        An object of another kind.
    """
    h = hashlib.sha256()
    _feed(h, obj)
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class _Stamped:
    """A recipe as the client sends it: with its :func:`content_digest` and the client's
    :func:`environment`, checked by the worker before it builds (:func:`_checked`)."""

    recipe: Any
    digest: str
    env: tuple[tuple[str, str], ...]

    @classmethod
    def of(cls, recipe: Recipe[Any]) -> _Stamped:
        return cls(recipe, content_digest(recipe), environment())


def _check(stamped: _Stamped) -> None:
    """Refuse a worker that would not compute what the client computes."""
    mine = environment()
    if mine != stamped.env:
        theirs = dict(stamped.env)
        diff = [
            f"{name} {v} here, {theirs.get(name, 'absent')} in the client"
            for name, v in mine
            if theirs.get(name) != v
        ] or ["another list of packages"]
        raise WorkerMismatchError(
            f"--scheduler: worker {socket.gethostname()} runs another environment than the "
            f"client ({'; '.join(diff)}): its results could differ; install the same versions "
            "on the workers",
            WorkerMismatch.ENVIRONMENT,
        )
    try:
        digest = content_digest(stamped.recipe)
    except (TypeError, AttributeError) as exc:
        digest = f"unreadable ({exc})"
    if digest != stamped.digest:
        raise WorkerMismatchError(
            f"--scheduler: worker {socket.gethostname()} reads the spec and matrices sent to "
            f"it as digest {digest[:16]}, the client wrote {stamped.digest[:16]}: another "
            "definition of rnmpct's classes on the worker; install the same rnmpct there",
            WorkerMismatch.RECIPE,
        )


@dataclass(frozen=True)
class LocalExecutor:
    """Runs the pieces in this process, in ``threads`` threads when there is more than one
    piece (numpy releases the GIL in its array loops; each piece is computed on its own, so
    the results do not depend on the threads).

    Attributes
    ----------
    threads : int
        Threads (1: one piece after the other).
    """

    threads: int = 1

    @property
    def remote(self) -> bool:
        """Always ``False``."""
        return False

    def pieces(self, n: int) -> int:
        """``threads``, at most ``n`` (at least 1).

        Parameters
        ----------
        n : int
            Items of the batch.

        Returns
        -------
        int
        """
        return max(1, min(self.threads, n))

    def map(
        self,
        fn: Callable[[Any, A], R],
        obj: Any,
        recipe: Recipe[Any] | None,
        items: Sequence[A],
    ) -> list[R]:
        """``[fn(obj, item) for item in items]`` (``recipe`` is not used).

        Parameters
        ----------
        fn : callable
            The function of a piece.
        obj : object
            Its first argument.
        recipe : Recipe or None
            Ignored.
        items : sequence
            The pieces.

        Returns
        -------
        list
            In the order of ``items``.
        """
        if len(items) > 1 and self.threads > 1:
            with ThreadPoolExecutor(max_workers=self.threads) as ex:
                return [f.result() for f in [ex.submit(fn, obj, it) for it in items]]
        return [fn(obj, it) for it in items]


# The objects a worker process built from recipes: a cache (each is a pure function of its
# recipe's key), kept at module level because the tasks of a dask worker share nothing
# else; at most two, the newest kept.
_BUILT: dict[tuple[str, str, tuple[tuple[str, str], ...]], Any] = {}
_BUILT_MAX = 2

# CasADi's symbolic layer is not thread-safe (see rnmpct_cli.sim.sweep): the pieces of one
# worker process, which may build CasADi functions lazily, take turns; processes run in
# parallel.
_CASADI_LOCK = threading.Lock()


def _built(stamped: _Stamped) -> Any:
    """The object of the stamped recipe in this process (checked and built on first use)."""
    recipe = stamped.recipe
    key = (recipe.key, stamped.digest, stamped.env)
    if key not in _BUILT:
        _check(stamped)
        obj = recipe.build()
        while len(_BUILT) >= _BUILT_MAX:
            _BUILT.pop(next(iter(_BUILT)))
        _BUILT[key] = obj
    return _BUILT[key]


def _run_piece(fn: Callable[[Any, A], R], stamped: _Stamped, item: A) -> R:
    """One piece on a worker: ``fn(recipe's object, item)``."""
    with _CASADI_LOCK:
        return fn(_built(stamped), item)


class DaskExecutor:
    """Runs the pieces as tasks of a dask.distributed cluster; gathered in submission order.

    Each recipe is scattered to every worker once per executor, with its
    :func:`content_digest` and this process's :func:`environment`; a worker checks both
    and builds its object once per process (:class:`Recipe`). Make one with
    :func:`connect_scheduler` (or from a ``dask.distributed.Client`` of your own, which it
    does not close).

    Parameters
    ----------
    client : dask.distributed.Client
        A connected client.
    own : bool
        Close the client in :meth:`close`.
    min_piece : int
        Fewest items of a piece (:meth:`pieces`; :data:`MIN_PIECE` by default).
    """

    def __init__(self, client: Any, own: bool = False, min_piece: int = MIN_PIECE) -> None:
        self.client = client
        self.min_piece = min_piece
        self._own = own
        self._scattered: dict[str, Any] = {}

    @property
    def remote(self) -> bool:
        """Always ``True``."""
        return True

    def pieces(self, n: int) -> int:
        """The worker threads of the cluster now, but no piece smaller than ``min_piece``
        items (at least 1): the interval tapes cost a fixed time per evaluation and
        instruction, so fewer, larger pieces are faster.

        Parameters
        ----------
        n : int
            Items of the batch.

        Returns
        -------
        int
        """
        threads = sum(self.client.nthreads().values())
        return max(1, min(threads, n // max(1, self.min_piece)))

    def map(
        self,
        fn: Callable[[Any, A], R],
        obj: Any,
        recipe: Recipe[Any] | None,
        items: Sequence[A],
    ) -> list[R]:
        """Submit ``fn(recipe's object, item)`` per item, gather the results in order.

        Parameters
        ----------
        fn : callable
            A module-level function.
        obj : object
            Not used (the workers build theirs from ``recipe``).
        recipe : Recipe
            Required.
        items : sequence
            The pieces.

        Returns
        -------
        list
            In the order of ``items``.

        Raises
        ------
        WorkerMismatchError
            A worker's environment or its reading of the recipe differs from this
            process's.
        """
        if recipe is None:
            raise ValueError("DaskExecutor.map needs a recipe for the workers' object")
        if not items:
            return []
        key = recipe.key
        if key not in self._scattered:
            stamped = _Stamped.of(recipe)
            self._scattered[key] = self.client.scatter(stamped, broadcast=True, hash=False)
        rec = self._scattered[key]
        data = self.client.scatter(list(items), hash=False)  # not embedded in the task graph
        futs = [self.client.submit(_run_piece, fn, rec, it, pure=False) for it in data]
        return list(self.client.gather(futs))

    def close(self) -> None:
        """Release the scattered recipes; close the client if this executor opened it."""
        self._scattered.clear()
        if self._own:
            self.client.close()


def _probe(address: str, timeout: float) -> None:
    """Refuse a malformed or unreachable address with one line (before dask tries it)."""
    try:
        from distributed.comm import parse_address, parse_host_port
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError(
            "--scheduler needs dask.distributed: pip install 'rnmpct[dask]'"
        ) from exc
    try:
        scheme, loc = parse_address(address)
        if scheme == "tcp":
            host, port = parse_host_port(loc)
    except (ValueError, TypeError) as exc:
        raise SchedulerError(f"--scheduler {address}: not a scheduler address: {exc}") from None
    if scheme == "tcp":
        try:
            with socket.create_connection((host, int(port)), timeout=timeout):
                pass
        except OSError as exc:
            raise SchedulerError(
                f"--scheduler {address}: no scheduler answers there ({exc.strerror or exc})"
            ) from None


def connect_scheduler(address: str, timeout: float = 10.0) -> DaskExecutor:
    """A :class:`DaskExecutor` on the scheduler at ``address`` (it closes its client).

    Parameters
    ----------
    address : str
        A dask.distributed scheduler address, e.g. ``"tcp://127.0.0.1:8786"``.
    timeout : float
        Seconds to wait for the connection (never changes a result).

    Returns
    -------
    DaskExecutor

    Raises
    ------
    SchedulerError
        A malformed address or one where no scheduler answers.
    MissingDependencyError
        Without dask.distributed (``pip install 'rnmpct[dask]'``).
    """
    _probe(address, timeout)
    from distributed import Client

    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except (OSError, ValueError) as exc:
        raise SchedulerError(f"--scheduler {address}: cannot connect: {exc}") from None
    return DaskExecutor(client, own=True)


@contextlib.contextmanager
def open_executor(address: str | None) -> Iterator[Executor]:
    """The executor of a command: local (one thread) without ``address``, else a
    :class:`DaskExecutor` on that scheduler, closed at the end.

    Parameters
    ----------
    address : str or None
        A dask.distributed scheduler address, or ``None``.

    Yields
    ------
    Executor
    """
    if address is None:
        yield LocalExecutor()
        return
    ex = connect_scheduler(address)
    try:
        yield ex
    finally:
        ex.close()
