"""The switch between the compiled kernels (numba) and the plain reference path, and numba's disk cache.

``RUNNING_LOAD_COMPILED=0`` in the environment selects the reference path (plain numpy/scipy,
what the kernels are tested against); anything else, or unset, the compiled kernels (the plain
path too where numba is not installed). The choice is read once, at import.

Kernels are compiled with ``cache=True``: the machine code is written to a cache directory and
loaded by the next process (no compile time at a node's start after the first run). numba puts
that cache beside the package's sources, which a colcon or system install may make read-only, so
when ``NUMBA_CACHE_DIR`` is not set and the package folder is not writable the cache goes to the
user's cache folder (``$XDG_CACHE_HOME/running_load/numba``, else ``~/.cache/running_load/numba``).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

#: the compiled kernels are used (``RUNNING_LOAD_COMPILED`` not ``0``)
ENABLED: bool = os.environ.get("RUNNING_LOAD_COMPILED", "1").strip() != "0"


def user_cache_dir() -> Path:
    """Where the kernels' machine code goes when the package folder is read-only."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "running_load" / "numba"


def cache_dir_for(package_dir: Path) -> Path | None:
    """The ``NUMBA_CACHE_DIR`` to set for a package installed at ``package_dir``: None when numba's default works."""
    if os.access(package_dir, os.W_OK):
        return None  # numba's own default: __pycache__ beside the sources
    return user_cache_dir()


def _configure_cache() -> None:
    # before numba is imported: it reads NUMBA_CACHE_DIR once, when its config loads
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    target = cache_dir_for(Path(__file__).resolve().parent)
    if target is not None:
        os.environ["NUMBA_CACHE_DIR"] = str(target)


def njit(func: F | None = None, *, ieee_division: bool = False) -> Any:
    """Compile ``func`` with numba (cached on disk); on the reference path return it unchanged.

    ``ieee_division``: a float division by zero gives inf or NaN as in C (numba's
    ``error_model="numpy"``) instead of raising ``ZeroDivisionError``: for ports of C code
    (:mod:`running_load.model.lm_kernels`) that rely on it. Used as ``@njit`` or
    ``@njit(ieee_division=True)``.
    """
    if func is None:
        return lambda f: njit(f, ieee_division=ieee_division)
    global ENABLED
    if not ENABLED:
        return func
    _configure_cache()
    try:
        import numba
    except ImportError:  # an install without the pinned numba (a bare ROS system) runs the plain path
        ENABLED = False
        return func
    error_model = "numpy" if ieee_division else "python"
    return numba.njit(cache=True, nogil=True, error_model=error_model)(func)


def kernels_cached(*kernels: Any) -> bool:
    """Whether numba's disk cache holds these compiled kernels (their index files exist).

    False means that the next call compiles them: a process's first start after an install
    spends most of a minute there (``compile_kernels`` does it ahead). True on the plain path
    and for anything that is not a cached numba function (nothing to compile, nothing to say).
    """
    for kernel in kernels:
        try:
            index = kernel._cache._cache_file._index_path  # numba's own cache locator (numba is pinned)
        except AttributeError:
            continue
        if not os.path.exists(index):
            return False
    return True


__all__ = ["ENABLED", "cache_dir_for", "kernels_cached", "njit", "user_cache_dir"]
