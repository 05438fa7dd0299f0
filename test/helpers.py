"""Helpers for tests that need no ROS."""

from __future__ import annotations

import hashlib
from pathlib import Path

from running_load.offline.reprocess import Collect


def tree_digest(folder: Path) -> str:
    """sha256 over every file below ``folder`` (names and bytes): the proof that an input was only read."""
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.name.encode())
            h.update(p.read_bytes())
    return h.hexdigest()


# The synthetic trunk signal is the force itself: it has no lag behind the force, so the
# population offsets the detector adds to the real trunk's edges (td_offset_s, to_offset_s) are
# zero when a test compares events with the synthetic stream's truth.
def zero_lag_settings(**kw: object) -> "DetectorSettings":  # noqa: F821 (imported inside)
    from running_load.segmentation import DetectorSettings

    # and the events at the sensor itself (its synthetic gyro, where a test gives one, moves no lever arm)
    settings: dict[str, object] = dict(
        td_offset_s=0.0,
        upper_back_td_shift_s=0.0,
        edge_toeoff_lag_s=0.0,
        edge_toeoff_lag_step_gain=0.0,
        pelvis_centre_td_shift_s=0.0,
        pelvis_centre_edge_lag_shift_s=0.0,
        pelvis_centre_edge_gain_shift=0.0,
        pelvis_lever_arm_m=0.0,
    )
    return DetectorSettings(**{**settings, **kw})  # type: ignore[arg-type]


def stumbling_stream(
    n_steps: int = 30, seed: int = 1, start_s: float = 0.0
) -> tuple["np.ndarray", "np.ndarray"]:  # noqa: F821
    """Running whose step times jump between 0.25 and 0.6 s at random (CV about 0.4): no rhythm to trust."""
    import numpy as np

    from running_load.signal.synthetic import running_stream

    rng = np.random.default_rng(seed)
    parts, t0 = [], start_s
    for _ in range(n_steps):
        step = float(rng.choice([0.25, 0.6]))
        # one steady stream's first step, cut from its touch-down (0.13 s in) to the next touch-down
        seg = running_stream(duration_s=1.0, step_s=0.7, contact_s=0.2, seed=int(rng.integers(1000)), jitter_s=0.0)
        keep = (seg.t_s >= 0.13) & (seg.t_s < 0.13 + step)
        parts.append((seg.t_s[keep] - 0.13 + t0, seg.accel_mps2[keep]))
        t0 += step
    t = np.concatenate([p[0] for p in parts])
    a = np.concatenate([p[1] for p in parts])
    keep = np.r_[True, np.diff(t) > 0]
    return t[keep], a[keep]


def bag_messages_by_topic(bag: Path) -> dict[str, list]:
    """Every message of a bag by topic: ``(stamp, bytes)``; a ``step`` as ``(stamp, names, values)``.

    The step's wall-clock ``fit_time_s`` is left out: two runs over the same input must give equal results
    but for it.
    """
    from running_load.io.bags import TYPESTORE, bag_reader

    out: dict[str, list] = {}
    with bag_reader(bag) as reader:
        for c, t, raw in reader.messages():
            if c.topic == "step":  # its fit_time_s is a wall time: every other value must be equal
                msg = TYPESTORE.deserialize_cdr(raw, c.msgtype)
                values = [v if v == v else "nan" for n, v in zip(msg.name, msg.position.tolist()) if n != "fit_time_s"]
                out.setdefault(c.topic, []).append((t, list(msg.name), values))
            else:
                out.setdefault(c.topic, []).append((t, bytes(raw)))
    return out


class EventLog(Collect):
    """A reprocessing sink that keeps the steps (a ``Collect``) and logs every call, in order."""

    def __init__(self) -> None:
        super().__init__()
        self.events: list[tuple] = []

    def step(self, step) -> None:  # noqa: ANN001
        super().step(step)
        self.events.append(("step", step.stance.touchdown_s, step.stance.toeoff_s))

    def reference(self, t_s: float, force_n: float) -> None:
        super().reference(t_s, force_n)
        self.events.append(("reference", t_s, force_n))

    def stream_time(self, t_s: float) -> None:
        self.events.append(("imu", t_s))
