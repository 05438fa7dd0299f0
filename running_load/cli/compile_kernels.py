"""Compile the numba kernels into their disk cache, so that the nodes' first start is as quick as the next ones.

A node compiles what is not cached at its start, before its first sample: a long wait after an
install (the fit's MINPACK port and the detector's per-sample kernel are most of it), a short
load once cached. Run this once after installing (``make venv`` does; after
``colcon build``: ``ros2 run running_load compile_kernels``). It runs the nodes' own warm-ups (the
detector, then each model's estimate of a few synthetic stances), so it compiles what they load.
The cache goes where the nodes look for it (:mod:`running_load.compiled`: a folder per version of
the kernels' sources); the folders of other versions are removed once this one is complete.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from running_load import compiled
from running_load.pipeline.config import load_model
from running_load.errors import SettingsError
from running_load.model import MODEL_NAMES
from running_load.model.registry import model_entry
from running_load.pipeline.steps import detector_kernels_cached, estimator_kernels_cached, warm_up, warm_up_detector


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="compile_kernels", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--model",
        action="append",
        choices=MODEL_NAMES,
        default=None,
        help="a model to compile for (repeatable; default: the default model, msd)",
    )
    parser.add_argument(
        "--all-models",
        action="store_true",
        help="every model of the registry (the segmented legs take a few seconds more)",
    )
    args = parser.parse_args(argv)
    if not compiled.ENABLED:
        print(
            "compile_kernels: the compiled kernels are off (RUNNING_LOAD_COMPILED=0 or numba missing): nothing to"
            " compile"
        )
        return 0
    names = list(MODEL_NAMES) if args.all_models else (args.model or [MODEL_NAMES[0]])
    before = detector_kernels_cached() and estimator_kernels_cached()
    start = time.perf_counter()
    seconds = warm_up_detector()
    print(f"compile_kernels: stance detector ready ({seconds:.1f} s)", flush=True)
    for name in names:
        try:
            model = load_model({**model_entry(name).example_params, "model": name})  # the catalogue fills the defaults
        except SettingsError as exc:  # a model that needs a calibration file's values: not compiled here
            print(f"compile_kernels: {name} skipped: {exc}")
            continue
        print(f"compile_kernels: model {name} ready ({warm_up(model):.1f} s)", flush=True)
    cached = detector_kernels_cached() and estimator_kernels_cached()
    print(
        f"compile_kernels: {'loaded from' if before else 'compiled into'} the cache in"
        f" {time.perf_counter() - start:.1f} s"
        + ("" if cached else "; the cache could not be written (a read-only install: set NUMBA_CACHE_DIR)")
    )
    if cached:
        removed = compiled.remove_other_versions()
        if removed:
            print(f"compile_kernels: removed {len(removed)} cache folder(s) of other versions of the kernels' sources")
    return 0 if cached else 1


if __name__ == "__main__":
    sys.exit(main())
