"""The compiled fit against the plain path (numpy and scipy's MINPACK, where numba is missing), and numba's cache.

The two paths do the same arithmetic in another order: a residual differs by ~1e-14. MINPACK
stops where an iteration no longer reduces the cost by its tolerance (``MsdFitter.tolerance``,
1e-4 relative), so the two stop within that of each other; a search that the evaluation budget
(``max_nfev``) ends can stop an iteration apart. The stated agreement:

* events, stamps, stance windows and errors equal; the flags equal but for FIT_FAILED (the budget
  reached on one path and not the other);
* every feature and fitted parameter within :data:`STOP_REL_TOL` relative on all but
  :data:`BUDGET_SHARE` of the steps, and within :data:`BUDGET_REL_TOL` on every step; the force
  curve likewise, relative to its peak.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from running_load import compiled

pytestmark = pytest.mark.skipif(not compiled.ENABLED, reason="RUNNING_LOAD_COMPILED=0: no kernel to compare")


@pytest.mark.slow
def test_read_only_package_puts_the_kernel_cache_in_the_user_cache(tmp_path: Path) -> None:
    # root ignores permission bits, so the read-only install is simulated where the package asks
    code = (
        "import os, pathlib\n"
        "import running_load\n"
        "pkg = pathlib.Path(running_load.__file__).resolve().parent\n"
        "real = os.access\n"
        "os.access = lambda p, m, **k: False if pathlib.Path(p).resolve() == pkg else real(p, m, **k)\n"
        "from running_load.model import msd_kernels\n"
        "import numba\n"
        "print(numba.config.CACHE_DIR)\n"
        "print(msd_kernels.residuals_from_modes._cache._cache_path)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    cache_dir, kernel_path = out.stdout.split()
    assert cache_dir == str(tmp_path / "xdg" / "running_load" / "numba" / compiled.kernel_sources_digest())
    assert kernel_path.startswith(cache_dir)
    # a writable package keeps its cache in its own __pycache__, and NUMBA_CACHE_DIR wins
    assert compiled.cache_dir_for(tmp_path) == tmp_path / "__pycache__" / "numba" / compiled.kernel_sources_digest(
        tmp_path
    )
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.stdout.split()[0] == str(tmp_path / "mine")


KERNEL_MODULE = """
from running_load.compiled import njit


@njit
def twice(x):
    return 2.0 * x
"""


def test_a_changed_kernel_source_gets_a_cache_of_its_own(tmp_path: Path) -> None:
    """A change in any kernel source names a new cache folder.

    numba checks a cached kernel against its own file only: a kernel it calls from another file,
    or a constant, can change under it.
    """
    import shutil

    pkg = Path(compiled.__file__).resolve().parent
    copy = tmp_path / "running_load"
    for rel in compiled.KERNEL_SOURCES:
        (copy / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(pkg / rel, copy / rel)
    assert compiled.kernel_sources_digest(copy) == compiled.kernel_sources_digest(pkg)
    before = compiled.cache_dir_for(copy)
    callee = copy / "model" / "msd_kernels.py"  # residuals_into, compiled into lm_kernels.lm_search
    callee.write_text(
        callee.read_text().replace("solve_small_into(ata, atb, lu, y)", "solve_small_into(ata, atb, lu, y)  # edited")
    )
    after = compiled.cache_dir_for(copy)
    assert after != before and after.parent == before.parent


def test_every_kernel_file_and_its_constants_are_in_the_digest() -> None:
    import re

    pkg = Path(compiled.__file__).resolve().parent
    listed = set(compiled.KERNEL_SOURCES)
    for path in sorted(pkg.rglob("*.py")):
        text = path.read_text()
        if not re.search(r"^@(compiled\.)?njit", text, re.M):
            continue
        rel = path.relative_to(pkg).as_posix()
        assert rel in listed, f"{rel} defines kernels: add it to compiled.KERNEL_SOURCES"
        # a module-level constant imported into a kernel's module is frozen into its machine code
        for module, names in re.findall(r"^from running_load\.([\w.]+) import \(?([^)\n]*)", text, re.M):
            if any(n.strip().split(" as ")[0].isupper() for n in names.split(",") if n.strip()):
                assert module.replace(".", "/") + ".py" in listed, (rel, module)


def test_compile_kernels_removes_only_other_versions_of_the_cache(tmp_path: Path, monkeypatch) -> None:
    current = compiled.cache_dir_for(tmp_path)
    other, foreign = current.parent / "0123456789ab", current.parent / "not-a-version"
    for d in (current, other, foreign):
        (d / "x").mkdir(parents=True)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))  # the user's own cache: nothing is ours to remove
    assert compiled.remove_other_versions(tmp_path) == [] and other.exists()
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(current))
    assert compiled.remove_other_versions(tmp_path) == [other]
    assert current.exists() and foreign.exists() and not other.exists()


CACHED_BEFORE_AND_AFTER = """
import sys
sys.path.insert(0, sys.argv[1])
from running_load import compiled
import tiny_kernel
before = compiled.kernels_cached(tiny_kernel.twice)
tiny_kernel.twice(1.5)
print(before, compiled.kernels_cached(tiny_kernel.twice), compiled.kernels_cached(len, "not a kernel"))
"""


@pytest.mark.slow
def test_kernels_cached_tells_a_first_start_from_the_next(tmp_path: Path) -> None:
    """False until numba has written the kernel's cache (the node then says it is compiling), True after."""
    (tmp_path / "tiny_kernel.py").write_text(KERNEL_MODULE)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    runs = [
        subprocess.run(
            [sys.executable, "-c", CACHED_BEFORE_AND_AFTER, str(tmp_path)],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        for _ in range(2)
    ]
    assert [r.stdout.split() for r in runs] == [["False", "True", "True"], ["True", "True", "True"]], [
        r.stderr for r in runs
    ]


def test_compile_kernels_leaves_the_nodes_kernels_in_the_cache(capsys) -> None:
    from running_load.cli import compile_kernels
    from running_load.pipeline.steps import detector_kernels_cached, estimator_kernels_cached

    assert compile_kernels.main(["--model", "msd", "--model", "direct"]) == 0
    out = capsys.readouterr().out
    assert "stance detector ready" in out and "model msd ready" in out and "model direct ready" in out
    assert detector_kernels_cached() and estimator_kernels_cached()


WARMED_KERNELS = """
import sys
from running_load.pipeline.steps import warm_up_detector
from running_load.segmentation import kernels as kn
before = {k for k, v in vars(kn).items() if hasattr(v, "signatures") and v.signatures}
warm_up_detector()
after = {k for k, v in vars(kn).items() if hasattr(v, "signatures") and v.signatures}
print(" ".join(sorted(after - before)))
"""


@pytest.mark.slow
def test_the_detector_warm_up_loads_the_kernels_of_a_sacral_imu_with_a_gyro() -> None:
    """The pelvis' centre's path (a gyro at the sacrum) runs in the warm-up.

    No kernel is first loaded at a live stance.
    """
    run = subprocess.run(
        [sys.executable, "-c", WARMED_KERNELS],
        capture_output=True,
        text=True,
        timeout=300,
        env=dict(os.environ, RUNNING_LOAD_COMPILED="1"),
    )
    assert run.returncode == 0, run.stderr
    warmed = set(run.stdout.split())
    assert {"free_fall_level", "free_fall_edges", "stance_means", "run"} <= warmed, warmed
