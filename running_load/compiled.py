"""The switch between the compiled kernels (numba) and the plain reference path, and numba's disk cache.

``RUNNING_LOAD_COMPILED=0`` in the environment selects the reference path (plain numpy/scipy,
what the kernels are tested against); anything else, or unset, the compiled kernels (the plain
path too where numba is not installed). The choice is read once, at import.

Kernels are compiled with ``cache=True``: the machine code is written to a cache directory and
loaded by the next process (no compile time at a node's start after the first run). numba checks
a cached kernel only against its own file: not against the kernels it calls in other files, whose
code it compiled in, nor the constants it imported (a change to ``msd_kernels.residuals_into``
alone would leave ``lm_kernels.lm_search``'s cached code, and every fit, unchanged). So the cache
lives in a folder named by a digest of the kernels' sources (:data:`KERNEL_SOURCES`): a changed
kernel file, an upgrade, gets a fresh folder and compiles once; ``compile_kernels`` removes the
folders of other versions. The folder lies under the package's ``__pycache__/numba``, or, where
the package folder is read-only (a colcon or system install), under the user's cache folder
(``$XDG_CACHE_HOME/running_load/numba``, else ``~/.cache/running_load/numba``). A
``NUMBA_CACHE_DIR`` set in the environment is used as it is (then clearing it after a change is
its owner's).
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

#: the compiled kernels are used (``RUNNING_LOAD_COMPILED`` not ``0``)
ENABLED: bool = os.environ.get("RUNNING_LOAD_COMPILED", "1").strip() != "0"


#: the package's files whose code numba compiles into a kernel, or whose constants it freezes there
#: (a test checks that every file with a kernel, and the constants they import, are listed)
KERNEL_SOURCES: tuple[str, ...] = (
    "compiled.py",
    "constants.py",
    "parameters.py",
    "signal/filters.py",
    "signal/stance.py",
    "model/msd_kernels.py",
    "model/lm_kernels.py",
    "model/segmented_legs/mechanics.py",
    "segmentation/kernels.py",
)
#: the name of one version's cache folder: 12 hex digits of the sources' digest
_VERSION_DIR = re.compile(r"[0-9a-f]{12}")


def kernel_sources_digest(package_dir: Path | None = None) -> str:
    """12 hex digits of the SHA-256 of :data:`KERNEL_SOURCES` (names and contents) in ``package_dir``."""
    pkg = package_dir if package_dir is not None else Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for rel in KERNEL_SOURCES:
        digest.update(rel.encode() + b"\0")
        try:
            digest.update((pkg / rel).read_bytes())
        except OSError:
            digest.update(b"\0missing\0")
    return digest.hexdigest()[:12]


def user_cache_dir() -> Path:
    """Where the kernels' machine code goes when the package folder is read-only (one folder per version inside)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "running_load" / "numba"


def cache_root_for(package_dir: Path) -> Path:
    """The folder that holds a cache folder per version of the kernels' sources, for a package at ``package_dir``."""
    if os.access(package_dir, os.W_OK):
        return package_dir / "__pycache__" / "numba"
    return user_cache_dir()


def cache_dir_for(package_dir: Path) -> Path:
    """The ``NUMBA_CACHE_DIR`` for a package installed at ``package_dir``: this version's folder."""
    return cache_root_for(package_dir) / kernel_sources_digest(package_dir)


def remove_other_versions(package_dir: Path | None = None) -> list[Path]:
    """Remove the cache folders of other versions of the kernels' sources beside this one's; return them.

    Only folders named as :func:`kernel_sources_digest` names them, and only under this package's
    own cache root (nothing when ``NUMBA_CACHE_DIR`` was set by the user).
    """
    if not _ours(os.environ.get("NUMBA_CACHE_DIR", "")):
        return []
    pkg = package_dir if package_dir is not None else Path(__file__).resolve().parent
    current = cache_dir_for(pkg)
    removed = []
    try:
        siblings = list(current.parent.iterdir())
    except OSError:
        return []
    for path in siblings:
        if path != current and path.is_dir() and _VERSION_DIR.fullmatch(path.name):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


def _ours(path: str) -> bool:
    """Whether ``path`` is a version folder of this package's caches, not a user's own setting.

    A version folder is ``.../numba/<12 hex>``.
    """
    p = Path(path)
    return bool(path) and p.parent.name == "numba" and _VERSION_DIR.fullmatch(p.name) is not None


def _configure_cache() -> None:
    # before numba is imported: it reads NUMBA_CACHE_DIR once, when its config loads. A value set
    # by the user stays; one inherited from a process of another copy of the package (its own
    # version folder) is replaced by this copy's
    current = os.environ.get("NUMBA_CACHE_DIR", "")
    if current and not _ours(current):
        return
    os.environ["NUMBA_CACHE_DIR"] = str(cache_dir_for(Path(__file__).resolve().parent))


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
    except ImportError as exc:  # an install without the pinned numba (a bare ROS system) runs the plain path
        from running_load import caused_by_ctrl_c

        if caused_by_ctrl_c(exc):
            raise  # a Ctrl-C inside numba's compiled modules' initialisation: not a missing numba
        ENABLED = False
        return func
    error_model = "numpy" if ieee_division else "python"
    return numba.njit(cache=True, nogil=True, error_model=error_model)(func)


def kernels_cached(*kernels: Any) -> bool:
    """Whether numba's disk cache holds these compiled kernels (their index files exist).

    False means that the next call compiles them: a process's first start after an install
    spends a long time there (``compile_kernels`` does it ahead). True on the plain path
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


__all__ = [
    "ENABLED",
    "KERNEL_SOURCES",
    "cache_dir_for",
    "cache_root_for",
    "kernel_sources_digest",
    "kernels_cached",
    "njit",
    "remove_other_versions",
    "user_cache_dir",
]
