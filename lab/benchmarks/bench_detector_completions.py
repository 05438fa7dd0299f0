"""The stance detector's stance completions: the compiled helpers against the plain ones, side by side.

A 10-minute 500 Hz synthetic running stream (``running_stream(duration_s=600, seed=3)``, 1665
stances) goes through the detector in chunks of 256 (``push_many``, as ``reprocess_bag`` feeds it),
the per-sample steps in their compiled kernel in both runs; one run completes the stances with
the compiled helpers (``compiled_completion=True``, the default on the compiled path), the other
with the plain numpy helpers (the reference path). Only ``StanceDetector._complete`` is timed
(per call, summed). The two runs alternate, several rounds in this process; the script prints
each round's times, their ratio and whether the two runs gave the same stances (every stamp,
sample and value, compared exactly). Never asserted: this machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

import numpy as np

from running_load import compiled
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.signal.synthetic import running_stream


class _TimedDetector(StanceDetector):
    """The detector with its stance completions timed."""

    complete_s: float = 0.0
    completions: int = 0

    def _complete(self, fall_t: float, t_now: float):  # type: ignore[no-untyped-def]
        t0 = time.perf_counter()
        try:
            return super()._complete(fall_t, t_now)
        finally:
            self.complete_s += time.perf_counter() - t0
            self.completions += 1


def _key(out: list) -> list[tuple]:
    """Everything a stance carries, NaN-safe, for an exact comparison."""
    rows = []
    for d in out:
        st = d.stance
        extra = tuple((k, repr(v)) for k, v in sorted(st.extra.items()))
        rows.append((
            st.touchdown_s, st.toeoff_s, d.declared_at_s, st.t_s.tobytes(), st.f_vertical_mps2.tobytes(), int(st.flags),
            st.step_time_s, st.impulse_period_s, d.index, repr(d.tilt_deg), d.foot.foot, repr(d.foot.confidence), extra,
        ))  # fmt: skip
    return rows


def _run(t: np.ndarray, acc: np.ndarray, chunk: int, compiled_completion: bool) -> tuple[_TimedDetector, list]:
    det = _TimedDetector(DetectorSettings(), compiled_path=True, compiled_completion=compiled_completion)
    out = []
    for i in range(0, len(t), chunk):
        out += det.push_many(t[i : i + chunk], acc[i : i + chunk])
    out += det.flush()
    return det, out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=600.0, help="stream length (s; default 600)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds (default 3)")
    parser.add_argument("--chunk", type=int, default=256, help="samples per push_many call (default 256)")
    args = parser.parse_args()
    if not compiled.ENABLED:
        print("RUNNING_LOAD_COMPILED=0: no compiled helpers to compare", file=sys.stderr)
        return 2
    if not (args.duration_s >= 10.0 and args.rounds >= 1 and args.chunk >= 1):
        print("--duration-s must be at least 10, --rounds and --chunk at least 1", file=sys.stderr)
        return 2
    s = running_stream(duration_s=args.duration_s, start_s=1_700_000_000.0, seed=3)
    t, acc = s.t_s, s.accel_mps2
    warm = min(len(t), 20_000)  # the kernels' load (or first compile) outside the timing
    _run(t[:warm], acc[:warm], args.chunk, True)
    _run(t[:warm], acc[:warm], args.chunk, False)
    ratios = []
    same = True
    print(f"stance completions, {args.duration_s:.0f} s of 500 Hz in chunks of {args.chunk} (per-sample steps compiled in both)")
    for r in range(args.rounds):
        fast, out_fast = _run(t, acc, args.chunk, True)
        plain, out_plain = _run(t, acc, args.chunk, False)
        same = same and _key(out_fast) == _key(out_plain) and fast.counters == plain.counters
        ratio = plain.complete_s / fast.complete_s if fast.complete_s > 0 else math.inf
        ratios.append(ratio)
        print(f"  round {r + 1}: plain helpers {plain.complete_s:.3f} s ({1e3 * plain.complete_s / plain.completions:.3f} ms a call), "
              f"compiled {fast.complete_s:.3f} s ({1e3 * fast.complete_s / fast.completions:.3f} ms a call) "
              f"over {fast.completions} calls, {len(out_fast)} stances: {ratio:.1f}x")
    print(f"median ratio {statistics.median(ratios):.1f}x; the same stances bit for bit: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
