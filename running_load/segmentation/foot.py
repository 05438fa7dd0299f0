"""Left or right foot of each stance, from the trunk's angular velocity (no ROS import).

What the six Hamner runners (2-5 m/s, pelvis and C7 virtual IMUs) show, as the right-stance minus
left-stance mean of the stance-mean angular velocity:

- the **upper trunk** turns left about the vertical (yaw rate > 0, z up) and rolls to the left
  (roll rate about the forward axis < 0) in a right-foot stance: every runner and speed;
- the **pelvis** rolls to the right (roll rate > 0: the swing side drops) in a right-foot stance:
  every runner and speed; the sign of its yaw differs between runners, so it does not decide;
- the mediolateral acceleration flips its sign with speed at the sacrum (the sensor sits behind
  the hips and swings with the pelvis' rotation): not used.

So the cue depends on where the sensor is worn (``sensor_site``): ``pelvis`` (sacrum, lower back)
uses the roll rate, ``upper_back`` the yaw rate minus the roll rate, and ``auto`` labels a stance
only when the pelvis rule and the upper-back yaw rule agree (else it is left empty).

One stance's cue can be small; steps alternate, so the labeller pools the alternated cues of the
last ``window`` stances (their parity counted from the step times, so a missed step does not swap
the feet) and labels a stance only when the pooled sign is certain: ``confidence`` is one minus
the two-sided p-value of a t-test on the pooled cues. Streams without angular velocity get no
labels (confidence 0).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import Deque

import numpy as np
import scipy.special

#: labels below this confidence are left empty
MIN_CONFIDENCE = 0.95
SITES = ("auto", "pelvis", "upper_back")


@dataclass(frozen=True)
class FootLabel:
    """The foot of one stance.

    Attributes:
        foot: ``"L"``, ``"R"``, or None when unsure.
        confidence: in [0, 1]; 0 without angular velocity or before three stances.
        yaw_rate_radps: the stance-mean yaw rate (NaN without angular velocity).
    """

    foot: str | None
    confidence: float
    yaw_rate_radps: float

    @property
    def foot_left(self) -> float:
        """1 for the left foot, 0 for the right, NaN when unsure (the ``step`` message field)."""
        return math.nan if self.foot is None else float(self.foot == "L")


class FootLabeller:
    """Causal left/right labelling of consecutive stances."""

    def __init__(self, window: int = 10, max_missed_steps: int = 3) -> None:
        self.window = window
        self.max_missed_steps = max_missed_steps
        self._hist: Deque[tuple[float, int, float, float]] = collections.deque(maxlen=window)  # td, parity, yaw, roll

    def reset(self) -> None:
        """Forget the history (a gap or a reset of the stream)."""
        self._hist.clear()

    def label(self, touchdown_s: float, yaw_rate_radps: float, roll_rate_radps: float, site: str = "auto") -> FootLabel:
        """Label the stance that touched down at ``touchdown_s`` (stances in time order).

        Args:
            touchdown_s: the stance's touch-down (s).
            yaw_rate_radps: stance-mean angular velocity about the vertical (NaN: no gyro).
            roll_rate_radps: stance-mean angular velocity about the forward axis.
            site: ``auto``, ``pelvis`` or ``upper_back``.
        """
        if site not in SITES:
            raise ValueError(f"site must be one of {SITES}, got {site!r}")
        if not (math.isfinite(yaw_rate_radps) and math.isfinite(roll_rate_radps)):
            self._hist.clear()
            return FootLabel(None, 0.0, yaw_rate_radps)
        parity = 0
        if self._hist:
            tds = [h[0] for h in self._hist] + [touchdown_s]
            step = float(np.median(np.diff(tds))) if len(tds) > 2 else tds[-1] - tds[-2]
            last_td, last_parity = self._hist[-1][0], self._hist[-1][1]
            steps = round((touchdown_s - last_td) / step) if step > 0 else 1
            if steps < 1 or steps > self.max_missed_steps:
                self._hist.clear()
            else:
                parity = (last_parity + steps) % 2
        self._hist.append((touchdown_s, parity, yaw_rate_radps, roll_rate_radps))
        if len(self._hist) < 3:
            return FootLabel(None, 0.0, yaw_rate_radps)
        sign = np.array([1.0 if p == parity else -1.0 for _, p, _, _ in self._hist])
        yaw = sign * np.array([h[2] for h in self._hist])
        roll = sign * np.array([h[3] for h in self._hist])
        if site == "pelvis":
            right, confidence = _pooled(roll)
        elif site == "upper_back":
            right, confidence = _pooled(yaw - roll)
        else:
            right_p, conf_p = _pooled(roll)
            right_u, conf_u = _pooled(yaw)
            right, confidence = right_p, (min(conf_p, conf_u) if right_p == right_u else 0.0)
        foot = ("R" if right else "L") if confidence >= MIN_CONFIDENCE else None
        return FootLabel(foot, confidence, yaw_rate_radps)


def _pooled(z: np.ndarray) -> tuple[bool, float]:
    """Sign of the pooled alternated cue (True: positive) and its confidence (1 - two-sided p)."""
    n = len(z)
    sd = float(np.std(z, ddof=1))
    mean = float(np.mean(z))
    if sd == 0 and mean == 0:
        return False, 0.0  # no cue at all: no side
    t_stat = abs(mean) / (sd / math.sqrt(n)) if sd > 0 else math.inf
    confidence = float(1.0 - 2.0 * scipy.special.stdtr(n - 1, -t_stat)) if math.isfinite(t_stat) else 1.0
    return mean > 0, confidence
