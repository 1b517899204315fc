"""Where compiled libraries live and which C compiler builds them: one place for the online
controller's compiled solvers (:mod:`rnmpct_cli.control.jit`) and the compiled interval
interpreter (:mod:`rnmpct_cli.certify.native`), a leaf beside ``errors.py``."""

from __future__ import annotations

import os
import shutil
from pathlib import Path


def cache_dir() -> Path:
    """``$RNMPCT_CACHE_DIR``, else ``$XDG_CACHE_HOME/rnmpct``, else ``~/.cache/rnmpct``.

    Returns
    -------
    pathlib.Path
        The directory of compiled libraries (it may not exist yet).
    """
    env = os.environ.get("RNMPCT_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "rnmpct"


def c_compiler() -> str | None:
    """``$CC``, else the first of ``cc``, ``gcc``, ``clang`` on the PATH.

    Returns
    -------
    str or None
        The compiler's command, ``None`` when there is none.
    """
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return name
    return None
