"""Parameters that every node declares besides its own catalogue (no ROS import)."""

from __future__ import annotations

from running_load.config import ParamSpec

NODE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("qos_depth", 1000, "subscription queue depth (a 500-1000 Hz stream needs about 1 s)", 1, 100000, read_only=True),
    ParamSpec("qos_reliability", "best_effort", "subscription reliability", choices=("best_effort", "reliable"), read_only=True),
    ParamSpec("diagnostics_period_s", 1.0, "period of /diagnostics (s)", 0.1, 60.0, read_only=True),
    ParamSpec("log_steps", True, "log one INFO line per stance or step (at most one per second); false: start and exit lines only"),
)

#: the stance detector's input batching
DETECTOR_NODE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "batch_period_s",
        0.002,
        "after handling the queued IMU messages, wait this long so that one wake-up serves several (s); adds at most this much latency; 0: one wake-up per message",
        0.0,
        0.05,
        read_only=True,
    ),
)
