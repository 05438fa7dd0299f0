"""The session a coach reads: bouts, cadence, left/right balance, cumulative load and trends (no ROS import).

One accumulator, fed the step summaries by name (the ``step`` message's fields) in time order,
used by the live estimator (the ``session`` topic) and by the offline report (``session.json``,
``summary.md``): both give the same figures for the same steps. Memory is constant: every
figure comes from running sums (the trends from the normal equations of their regressions),
only the bouts are listed.

Which steps count: an estimated step that is not flagged implausible and whose duty factor,
where known, is at most 0.5 (walking has double support: contact longer than flight plus the
other foot's contact). A bout of running ends when no such step came for ``running_timeout_s``.

Figures (NaN where nothing stands behind them):

* ``steps``, ``bouts``, ``running_time_s`` (per bout: first touch-down to last touch-down plus
  the last step time), ``cadence_spm`` (60 / mean step time), ``speed_mps`` and ``distance_m``
  where a speed is known (the step's ``speed_mps``); means of the per-step figures.
* balance of contact time, active peak, impulse and average loading rate:
  ``(mean_L - mean_R) / ((mean_L + mean_R) / 2)`` in %, with a 95 % interval (Welch's standard
  error of the difference, Student t) and the labelled steps of each foot (``n_left``, ``n_right``).
  The average loading rate is taken to the impact peak where a step's curve has a transient
  and to the active peak where it has none, two rates severalfold apart on one step
  (:mod:`running_load.features.loading`): its balance and mean take only the steps of the session's
  majority (``loading_rate_over_impact``: 1 the impact peak, 0 the active peak; a tie is 0), so
  that a few steps with a transient do not pass as a foot's higher loading rate. The estimate can
  draw a transient on a few steps where the force has none, and the force can have one on most
  steps of a runner: mixing the two bases puts the balance far off the force's, like with like
  brings it closer (``runner_metrics`` compares them on the Hamner trials).
* cumulative load: ``impulse_bws`` summed (BW s), and the bone-loading index
  ``sum(peak_bw^k)`` (BW^k) with ``k = 4``: the daily stress stimulus of Carter, Fyhrie & Whalen
  (1987, J Biomech 20:785-794), with the exponent Whalen, Carter & Steele (1988, J Biomech
  21:825-837) fitted to bone density (3-8 in their data, 4 their choice): a step at twice the
  peak counts sixteen times. ``peak_bw`` is the larger of the step's impact and active peaks.
  Per session and per bout.
* trends: the least-squares slope of contact time, vertical stiffness and active peak against
  the session's time, in % of the session's fitted start value per 10 minutes, with a 95 %
  interval (ordinary least squares, Student t: steps taken as independent, so a slow wander
  that is not a straight line widens the residual, not the interval's width per se); the
  balance trend is the slope of the left-minus-right difference (the interaction of foot and
  time in one regression), in percentage points per 10 minutes. No trend for a session shorter
  than :data:`MIN_TREND_SPAN_S`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.special

#: the bone-loading index's exponent (Whalen, Carter & Steele 1988; module docstring)
BONE_LOADING_EXPONENT = 4.0
#: features of the left/right balance
BALANCE_FEATURES: tuple[str, ...] = ("contact_time_s", "active_peak_bw", "impulse_bws", "loading_rate_avg_bwps")
#: features of the trends (relative slopes)
TREND_FEATURES: tuple[str, ...] = ("contact_time_s", "vertical_stiffness_kn_per_m", "active_peak_bw")
#: features whose balance trend is reported
BALANCE_TREND_FEATURES: tuple[str, ...] = ("contact_time_s", "active_peak_bw")
#: per-step figures whose session mean is reported
MEAN_FEATURES: tuple[str, ...] = (
    "contact_time_s",
    "flight_time_s",
    "duty_factor",
    "vertical_oscillation_m",
    "vertical_stiffness_kn_per_m",
    "leg_stiffness_kn_per_m",
    "active_peak_bw",
    "impact_peak_bw",
    "loading_rate_avg_bwps",
    "confidence",
)
#: a step with a duty factor above this is walking, not running
MAX_RUNNING_DUTY_FACTOR = 0.5
#: the trends' time unit (s)
TREND_UNIT_S = 600.0
#: a session shorter than this (first to last running step, s) has no trend: a slope over a few
#: seconds extrapolated to 10 minutes says nothing
MIN_TREND_SPAN_S = 60.0
_IMPLAUSIBLE_FLAG = 64  # StanceFlag.IMPLAUSIBLE (the step message carries the flags as a number)
_LR = "loading_rate_avg_bwps"


@dataclass(frozen=True)
class SessionSettings:
    """How steps are grouped into a session.

    Attributes:
        running_timeout_s: a bout ends after this long without a running step (s).
        period_s: the live ``session`` message's period (s).
    """

    running_timeout_s: float = 5.0
    period_s: float = 10.0


@dataclass
class _Moments:
    """Count, sum and sum of squares of one feature (one foot)."""

    n: int = 0
    s: float = 0.0
    ss: float = 0.0

    def add(self, v: float) -> None:
        self.n += 1
        self.s += v
        self.ss += v * v

    def mean(self) -> float:
        return self.s / self.n if self.n else math.nan

    def var(self) -> float:
        if self.n < 2:
            return math.nan
        return max((self.ss - self.s * self.s / self.n) / (self.n - 1), 0.0)


class _Regression:
    """Ordinary least squares kept as its normal equations (constant memory, exact)."""

    def __init__(self, p: int) -> None:
        self.xtx = np.zeros((p, p))
        self.xty = np.zeros(p)
        self.yty = 0.0
        self.n = 0

    def add(self, x: np.ndarray, y: float) -> None:
        self.xtx += np.outer(x, x)
        self.xty += x * y
        self.yty += y * y
        self.n += 1

    def solve(self) -> tuple[np.ndarray, np.ndarray, int] | None:
        """(coefficients, their covariance, residual degrees of freedom), None when not identified."""
        p = len(self.xty)
        dof = self.n - p
        if dof < 2 or np.linalg.cond(self.xtx) > 1e12:
            return None
        inv = np.linalg.inv(self.xtx)
        beta = inv @ self.xty
        rss = max(self.yty - 2 * beta @ self.xty + beta @ self.xtx @ beta, 0.0)
        return beta, inv * (rss / dof), dof


@dataclass
class Bout:
    """One bout of running.

    Attributes:
        start_s / end_s: first touch-down, last touch-down plus its step time (s, sensor time).
        steps: running steps in it.
        impulse_bws: their impulses summed (BW s).
        bone_loading_index: their ``peak_bw^k`` summed (BW^k).
    """

    start_s: float
    end_s: float
    steps: int = 0
    impulse_bws: float = 0.0
    bone_loading_index: float = 0.0

    def as_dict(self) -> dict[str, float]:
        """The bout's figures by name."""
        return {
            "start_s": self.start_s,
            "end_s": self.end_s,
            "duration_s": self.end_s - self.start_s,
            "steps": float(self.steps),
            "impulse_bws": self.impulse_bws,
            "bone_loading_index": self.bone_loading_index,
        }


def _finite(fields: Mapping[str, float], name: str) -> float:
    v = fields.get(name, math.nan)
    try:
        v = float(v)
    except (TypeError, ValueError):
        return math.nan
    return v if math.isfinite(v) else math.nan


@dataclass
class SessionSummary:
    """Steps in, the session's figures out (module docstring)."""

    settings: SessionSettings = field(default_factory=SessionSettings)

    def __post_init__(self) -> None:
        self.steps_seen = 0
        self.steps = 0
        self.not_running = 0  # estimated steps left out: implausible or walking
        self.bouts: list[Bout] = []
        self._t0 = math.nan
        self._last_td = math.nan
        self._step_time = _Moments()
        self._speed = _Moments()
        self._distance_m = 0.0
        self._impulse_bws = 0.0
        self._bone = 0.0
        self._means = {f: _Moments() for f in MEAN_FEATURES if f != _LR}
        self._feet = {f: (_Moments(), _Moments()) for f in BALANCE_FEATURES if f != _LR}
        # the loading rate's moments by its basis (True: to the impact peak; module docstring)
        self._lr_feet = {basis: (_Moments(), _Moments()) for basis in (False, True)}
        self._lr_means = {basis: _Moments() for basis in (False, True)}
        # trend: y ~ 1 + t; balance trend: y ~ 1 + t + s + s t (s = +1/2 left, -1/2 right)
        self._trend = {f: _Regression(2) for f in TREND_FEATURES}
        self._balance_trend = {f: _Regression(4) for f in BALANCE_TREND_FEATURES}
        self.last_stamp_s = math.nan

    @staticmethod
    def is_running(fields: Mapping[str, float]) -> bool:
        """A step that counts: plausible, and not walking where its duty factor is known."""
        flags = _finite(fields, "flags")
        if math.isfinite(flags) and int(flags) & _IMPLAUSIBLE_FLAG:
            return False
        if not math.isfinite(_finite(fields, "contact_time_s")):
            return False
        duty = _finite(fields, "duty_factor")
        return not (math.isfinite(duty) and duty > MAX_RUNNING_DUTY_FACTOR)

    def add(self, touchdown_s: float, fields: Mapping[str, float]) -> bool:
        """One estimated step (its summary fields by name); returns whether it counted as running."""
        self.steps_seen += 1
        self.last_stamp_s = touchdown_s
        if not self.is_running(fields):
            self.not_running += 1
            return False
        self.steps += 1
        step_time = _finite(fields, "step_time_s")
        if not self.bouts or touchdown_s - self._last_td > self.settings.running_timeout_s:
            self.bouts.append(Bout(touchdown_s, touchdown_s))
            step_time = math.nan  # the time since the last bout is no step
        bout = self.bouts[-1]
        if math.isnan(self._t0):
            self._t0 = touchdown_s
        self._last_td = touchdown_s
        bout.steps += 1
        bout.end_s = touchdown_s + (step_time if math.isfinite(step_time) else 0.0)
        if math.isfinite(step_time):
            self._step_time.add(step_time)
        speed = _finite(fields, "speed_mps")
        if math.isfinite(speed):
            self._speed.add(speed)
            if math.isfinite(step_time):
                self._distance_m += speed * step_time
        impulse = _finite(fields, "impulse_bws")
        peak = max(
            _finite(fields, "impact_peak_bw"),
            _finite(fields, "active_peak_bw"),
            key=lambda v: -math.inf if math.isnan(v) else v,
        )
        if math.isfinite(impulse):
            self._impulse_bws += impulse
            bout.impulse_bws += impulse
        if math.isfinite(peak) and peak > 0:
            bli = peak**BONE_LOADING_EXPONENT
            self._bone += bli
            bout.bone_loading_index += bli
        for f, m in self._means.items():
            v = _finite(fields, f)
            if math.isfinite(v):
                m.add(v)
        foot = _finite(fields, "foot_left")
        side = 0.5 if foot >= 0.5 else -0.5 if foot >= 0 else math.nan
        t = (touchdown_s - self._t0) / TREND_UNIT_S
        for f, (left, right) in self._feet.items():
            v = _finite(fields, f)
            if math.isfinite(v) and math.isfinite(side):
                (left if side > 0 else right).add(v)
        rate = _finite(fields, _LR)
        if math.isfinite(rate):
            basis = _finite(fields, "loading_rate_over_impact") >= 0.5  # unknown (NaN): the active peak's
            self._lr_means[basis].add(rate)
            if math.isfinite(side):
                self._lr_feet[basis][0 if side > 0 else 1].add(rate)
        for f, reg in self._trend.items():
            v = _finite(fields, f)
            if math.isfinite(v):
                reg.add(np.array([1.0, t]), v)
        for f, reg in self._balance_trend.items():
            v = _finite(fields, f)
            if math.isfinite(v) and math.isfinite(side):
                reg.add(np.array([1.0, t, side, side * t]), v)
        return True

    # ------------------------------------------------------------------------------ figures
    def figures_cumulative(self) -> tuple[float, float]:
        """(cumulative impulse in BW s, bone-loading index) so far."""
        return self._impulse_bws, self._bone

    def _lr_basis(self) -> bool:
        """The loading rate's basis of the session's figures: the majority's (True: the impact peak)."""
        return self._lr_means[True].n > self._lr_means[False].n

    def _foot_moments(self, feature: str) -> tuple[_Moments, _Moments]:
        return self._lr_feet[self._lr_basis()] if feature == _LR else self._feet[feature]

    def _balance(self, feature: str) -> tuple[float, float, int, int]:
        left, right = self._foot_moments(feature)
        nan = math.nan
        if left.n < 2 or right.n < 2:
            return nan, nan, left.n, right.n
        ml, mr = left.mean(), right.mean()
        mean = 0.5 * (ml + mr)
        if not mean:
            return nan, nan, left.n, right.n
        vl, vr = left.var() / left.n, right.var() / right.n
        se = math.sqrt(vl + vr)
        # Welch-Satterthwaite degrees of freedom
        den = (vl**2 / (left.n - 1) + vr**2 / (right.n - 1)) if (vl or vr) else 0.0
        dof = (vl + vr) ** 2 / den if den > 0 else float(left.n + right.n - 2)
        half = float(scipy.special.stdtrit(dof, 0.975)) * se
        return 100 * (ml - mr) / mean, 100 * half / mean, left.n, right.n

    def _span_s(self) -> float:
        return self._last_td - self._t0 if self.steps else 0.0

    def _trend_pct(self, feature: str) -> tuple[float, float]:
        return self._relative_slope(self._trend[feature], 1)

    def _balance_trend_pp(self, feature: str) -> tuple[float, float]:
        return self._relative_slope(self._balance_trend[feature], 3)

    def _relative_slope(self, fit: _Regression, k: int) -> tuple[float, float]:
        """Coefficient ``k`` of a running fit over its intercept, in %, and its 95 % half-interval."""
        sol = fit.solve() if self._span_s() >= MIN_TREND_SPAN_S else None
        if sol is None:
            return math.nan, math.nan
        beta, cov, dof = sol
        if not beta[0]:
            return math.nan, math.nan
        half = float(scipy.special.stdtrit(dof, 0.975)) * math.sqrt(cov[k, k])
        return 100 * beta[k] / beta[0], 100 * half / abs(beta[0])

    def figures(self) -> dict[str, float]:
        """Every figure by name (what the ``session`` message carries, in this order)."""
        running = sum(b.end_s - b.start_s for b in self.bouts)
        mean_step = self._step_time.mean()
        out: dict[str, float] = {
            "steps": float(self.steps),
            "steps_not_running": float(self.not_running),
            "bouts": float(len(self.bouts)),
            "running_time_s": float(running),
            "cadence_spm": 60.0 / mean_step if mean_step > 0 else math.nan,
            "speed_mps": self._speed.mean(),
            "distance_m": self._distance_m if self._speed.n else math.nan,
            "cumulative_impulse_bws": self._impulse_bws,
            "bone_loading_index": self._bone,
            "bone_loading_exponent": BONE_LOADING_EXPONENT,
            "bout_steps": float(self.bouts[-1].steps) if self.bouts else 0.0,
            "bout_impulse_bws": self.bouts[-1].impulse_bws if self.bouts else 0.0,
            "bout_bone_loading_index": self.bouts[-1].bone_loading_index if self.bouts else 0.0,
        }
        for f in MEAN_FEATURES:
            out[f"mean.{f}"] = (self._lr_means[self._lr_basis()] if f == _LR else self._means[f]).mean()
        out["loading_rate_over_impact"] = float(self._lr_basis())
        for f in BALANCE_FEATURES:
            pct, ci, nl, nr = self._balance(f)
            out[f"balance.{f}_pct"] = pct
            out[f"balance.{f}_ci95_pct"] = ci
            out[f"balance.{f}_n_left"] = float(nl)
            out[f"balance.{f}_n_right"] = float(nr)
            left, right = self._foot_moments(f)
            out[f"balance.{f}_left"] = left.mean()
            out[f"balance.{f}_right"] = right.mean()
        for f in TREND_FEATURES:
            slope, ci = self._trend_pct(f)
            out[f"trend.{f}_pct_per_10min"] = slope
            out[f"trend.{f}_ci95_pct_per_10min"] = ci
        for f in BALANCE_TREND_FEATURES:
            slope, ci = self._balance_trend_pp(f)
            out[f"trend.balance.{f}_pp_per_10min"] = slope
            out[f"trend.balance.{f}_ci95_pp_per_10min"] = ci
        return out

    def as_json(self) -> dict[str, Any]:
        """``session.json``: the figures (NaN as null), the bouts and the settings."""

        def clean(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {
            "figures": {k: clean(v) for k, v in self.figures().items()},
            "bouts": [{k: clean(v) for k, v in b.as_dict().items()} for b in self.bouts],
            "settings": {
                "running_timeout_s": self.settings.running_timeout_s,
                "bone_loading_exponent": BONE_LOADING_EXPONENT,
            },
        }
