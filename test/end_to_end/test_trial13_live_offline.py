"""The bundled trial 13 (auto axes) gives the same steps live and offline.

Offline used to flush the detector at the end of the recording and fit the last, cut-off stance
(168 ms, 4.87 BW impact, 573 BW/s, flags 0): 15 steps offline, 14 live. Now the recording's end
completes no stance offline either, and a step with implausible features is flagged.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from live_harness import Harness, _start_pair, _stop  # noqa: E402

from running_load.pipeline.config import detector_settings, load_model  # noqa: E402
from running_load.io.bags import write_recording_bag  # noqa: E402
from running_load.io.csv_recording import read_csv_recording  # noqa: E402
from running_load.offline.reprocess import reprocess  # noqa: E402
from running_load.pipeline.steps import PLAUSIBLE, StepPipeline  # noqa: E402
from running_load.segmentation import StanceDetector  # noqa: E402
from running_load.signal.stance import StanceFlag  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
TRIAL13 = REPO / "data" / "sample" / "alcantara2022_trial13_4.17mps_-10deg.csv"
MASS = 76.8


def test_trial13_same_steps_live_and_offline(harness: Harness, tmp_path: Path) -> None:
    rec = read_csv_recording(TRIAL13)
    t_ns = np.round((rec.t_s + 1.0) * 1e9).astype(np.int64)
    write_recording_bag(tmp_path / "t13", t_ns * 1e-9, rec.accel_mps2, rec.force_n)
    offline = reprocess(tmp_path / "t13", None, detector_settings({}), load_model({}), MASS)
    assert offline.counters["stances_unfinished_at_end"] == 1  # the cut-off last stance
    procs = _start_pair(tmp_path, ["-p", "qos_reliability:=reliable"], ["-p", "body_mass_kg:=76.8"])
    try:
        harness.wait_for_graph(tmp_path)
        harness.publish(t_ns, rec.accel_mps2, rate_factor=2.0)
        harness.wait_for(lambda: len(harness.steps) >= len(offline.steps), 30)
        time.sleep(1.0)  # nothing more may come
    finally:
        codes = _stop(procs)
    assert codes == [0, 0]
    live = harness.steps
    assert len(live) == len(offline.steps) == 14
    for msg, off in zip(live, offline.steps):
        assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == round(off.stance.touchdown_s * 1e9)
        d = dict(zip(msg.name, msg.position))
        for key in ("contact_time_s", "impact_peak_bw", "active_peak_bw", "loading_rate_avg_bwps", "flags"):
            want = off.features.as_dict()[key] if key != "flags" else float(int(off.flags))
            assert (math.isnan(d[key]) and math.isnan(want)) or d[key] == pytest.approx(want, rel=1e-9, abs=1e-9), key


def test_the_cut_off_stance_is_flagged_implausible_where_it_is_still_fitted() -> None:
    """StepPipeline.flush() still completes it (the detector's own end of stream); the flag says if it is plausible.

    (With the ap_extrema events this last stance was 168 ms long with 4.87 BW of impact; the
    free_fall_edges events time it within the limits, and offline drops it anyway.)
    """
    rec = read_csv_recording(TRIAL13)
    pipe = StepPipeline(StanceDetector(detector_settings({})), load_model({}), MASS)
    steps = pipe.push_many(rec.t_s, rec.accel_mps2)
    last = pipe.flush()
    assert len(steps) == 14 and len(last) == 1
    f = last[0].features.as_dict()
    # a NaN feature (no impact peak without a transient) is not judged
    outside = any(np.isfinite(f[k]) and not lo <= f[k] <= hi for k, (lo, hi) in PLAUSIBLE.items())
    assert bool(last[0].flags & StanceFlag.IMPLAUSIBLE) == outside
    # the flag itself: the same stance with the old events is outside the limits and flagged
    old = StepPipeline(StanceDetector(detector_settings({"event_method": "ap_extrema"})), load_model({}), MASS)
    old.push_many(rec.t_s, rec.accel_mps2)
    (cut,) = old.flush()
    assert cut.flags & StanceFlag.IMPLAUSIBLE
    assert not any(s.flags & StanceFlag.IMPLAUSIBLE for s in steps)
