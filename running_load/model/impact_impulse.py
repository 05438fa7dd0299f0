"""``clark_impulse`` and ``msd_impact``: the force as two impulses, the lower limb's impact drawn apart.

Clark, Ryan and Weyand (2017, J Exp Biol 220:247) split the body into the stance foot and shank
(``m1 = 0.08 M``) and the rest (``m2 = 0.92 M``), and draw the vertical force as the sum of two
impulses, each a raised cosine::

    F_i(t) = A_i / 2 (1 + cos(pi (t - B_i) / C_i))   for |t - B_i| <= C_i, else 0
    int F_i dt = A_i C_i

* ``F1``, the lower limb's deceleration at impact: centred on ``B1 = t1``, the time of the impact
  peak, with half-width ``C1 = t1`` (the impact lasts ``2 t1``); its impulse ``J1 = m1 dv1`` stops
  the lower limb's vertical touch-down velocity ``dv1``;
* ``F2``, the rest of the body: ``B2 = C2 = Tc / 2`` (the whole contact), with the impulse that is
  left of the step's, ``J2 = M g T_step - J1`` (steady running: the stance impulse balances body
  weight over the step).

Inputs here: contact time and step time (the stance), and ``t1`` from the trunk signal's own
transient: the most prominent peak of the trunk's vertical specific force in the first quarter of
the contact (its prominence at least ``impact_trunk_prominence_bw``); without one the step has no
impact impulse (``J1 = 0``) and so no transient. The paper takes ``dv1`` from the ankle; a trunk
sensor does not see it, so ``impact_velocity_mps`` is a parameter. The defaults are set a priori
(Clark's geometry, ``C1 = t1``; 1 m/s), not fitted: ``python -m lab.validation.impact``
tunes them leaving one speed-and-slope condition out and reports the held-out figures. The
limit: the trunk's transient, 20 Hz low-passed at the source, times and sizes the force's
impact only roughly.

``msd_impact`` keeps the fitted two-mass model (``msd``, :mod:`running_load.model.msd_estimator`)
for the body's impulse instead of Clark's raised cosine ``F2``, scaled by ``1 - J1 / J_msd`` so that
the stance impulse stays the fitted one, and adds the same ``F1``: the fit's smooth force keeps
its active peak and the impact is drawn where the trunk shows it.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.signal

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import SettingsError, StanceInputError
from running_load.features.loading import IMPACT_WINDOW
from running_load.model.base import (
    PREPROCESSING_KEYS,
    PREPROCESSING_PARAMS,
    ModelEntry,
    Preprocessing,
    StepEstimate,
    Variant,
    flags_for,
    interp_evaluator,
    preprocessing_settings,
)
from running_load.model.msd_estimator import FIT_KEYS, MSD, MsdModel
from running_load.model.msd_estimator import PARAMS as MSD_PARAMS
from running_load.model.msd_estimator import check_params as msd_check_params
from running_load.model.msd_estimator import from_params as msd_from_params
from running_load.parameters import ParamSpec
from running_load.signal.filters import FloatArray
from running_load.signal.stance import Stance, prepare_stance

#: Clark et al. (2017): the stance foot and shank's share of body mass
LOWER_LIMB_FRACTION = 0.08


def raised_cosine(t: FloatArray, area: float, centre_s: float, half_width_s: float) -> FloatArray:
    """A raised-cosine pulse of the given area (its integral), centre and half-width."""
    t = np.asarray(t, dtype=float)
    if half_width_s <= 0 or area == 0:
        return np.zeros_like(t)
    amplitude = area / half_width_s
    x = (t - centre_s) / half_width_s
    return np.where(np.abs(x) <= 1.0, 0.5 * amplitude * (1.0 + np.cos(np.pi * np.clip(x, -1.0, 1.0))), 0.0)


def trunk_impact_time(
    t_rel_s: FloatArray, f_vertical_mps2: FloatArray, contact_time_s: float, prominence_bw: float
) -> float | None:
    """Time from touch-down (s) of the trunk signal's impact transient, or None without one.

    The most prominent peak (``scipy.signal.find_peaks``) of the vertical specific force in the
    first quarter of the contact, counted when its prominence reaches ``prominence_bw`` (in g).
    """
    bw = np.asarray(f_vertical_mps2, dtype=float) / G
    peaks, props = scipy.signal.find_peaks(bw, prominence=max(prominence_bw, 0.0))
    if not len(peaks):
        return None
    t_pk = np.asarray(t_rel_s)[peaks]
    early = (t_pk > 0.0) & (t_pk <= IMPACT_WINDOW[1] * contact_time_s)
    if not np.any(early):
        return None
    k = int(np.argmax(np.where(early, props["prominences"], -np.inf)))
    return float(t_pk[k])


@dataclass
class ImpactSettings:
    """How the lower limb's impact impulse is drawn.

    Attributes:
        impact_velocity_mps: the lower limb's vertical touch-down velocity that the impact stops (m/s).
        lower_limb_fraction: the lower limb's share of body mass (Clark et al. 2017: 0.08).
        trunk_prominence_bw: smallest prominence (g) of the trunk's peak that counts as a transient.
        trunk_cutoff_hz: low-pass of the trunk signal before its transient is searched (Hz).
        half_width_ratio: ``C1 / t1`` (Clark et al.: 1, the impact from touch-down to ``2 t1``).
    """

    impact_velocity_mps: float = 1.0
    lower_limb_fraction: float = LOWER_LIMB_FRACTION
    trunk_prominence_bw: float = 0.2
    trunk_cutoff_hz: float = 30.0
    half_width_ratio: float = 1.0

    def __post_init__(self) -> None:
        checks = (
            ("impact_velocity_mps", 0.0, 20.0),
            ("lower_limb_fraction", 0.0, 0.5),
            ("trunk_prominence_bw", 0.0, 10.0),
            ("trunk_cutoff_hz", 1.0, 1000.0),
            ("half_width_ratio", 0.1, 1.0),
        )
        for name, lo, hi in checks:
            v = getattr(self, name)
            if not (np.isfinite(v) and lo <= v <= hi):
                raise SettingsError(f"{name} must be within [{lo}, {hi}], got {v!r}")

    def impact_time(self, stance: Stance, grid_rate_hz: float) -> float | None:
        """``t1`` of a stance from its trunk signal (s from touch-down), or None."""
        prep = prepare_stance(stance, self.trunk_cutoff_hz, grid_rate_hz)
        return trunk_impact_time(prep.t_s, prep.f_vertical_mps2, prep.contact_time_s, self.trunk_prominence_bw)

    def impact_impulse_nskg(self) -> float:
        """``J1 / M = (m1 / M) dv1`` (N s/kg)."""
        return self.lower_limb_fraction * self.impact_velocity_mps


@dataclass
class ClarkImpulseModel:
    """``clark_impulse`` (``body="raised_cosine"``) and ``msd_impact`` (``body="msd"``)."""

    impact: ImpactSettings = field(default_factory=ImpactSettings)
    preprocessing: Preprocessing = field(default_factory=Preprocessing)
    body: str = "raised_cosine"
    msd: MsdModel | None = None

    @property
    def name(self) -> str:
        return "msd_impact" if self.body == "msd" else "clark_impulse"

    def estimate(self, stance: Stance) -> StepEstimate:
        start = time.perf_counter()
        prep = self.preprocessing.prepare(stance)
        tc = prep.contact_time_s
        t = prep.t_s
        t1 = self.impact.impact_time(stance, self.preprocessing.grid_rate_hz)
        j1 = self.impact.impact_impulse_nskg() if t1 is not None else 0.0
        # impact_time_s 0 (and no impulse) where the trunk shows no transient: parameters stay finite
        params: dict[str, float] = {"impact_time_s": float(t1) if t1 is not None else 0.0, "impact_impulse_nskg": j1}
        if self.body == "msd":
            assert self.msd is not None
            base = self.msd.estimate(stance)
            body = base.grf_per_kg
            j_body = float(np.trapezoid(body, t))
            if j_body <= 0:
                raise StanceInputError("the two-mass fit has no positive impulse over the stance")
            j1 = min(j1, 0.5 * j_body)  # the impact never takes more than half the stance's impulse
            grf = body * (1.0 - j1 / j_body)
            flags, step = base.flags, base.step_time_s
            params.update(base.params)
        else:
            step = stance.balance_period_s
            if step is None or step <= tc:
                raise StanceInputError("clark_impulse needs the step time (longer than the contact); none is known")
            j_total = G * step
            j1 = min(j1, 0.5 * j_total)
            grf = raised_cosine(t, j_total - j1, 0.5 * tc, 0.5 * tc)
            flags = flags_for(stance, True, step)
        if t1 is not None:
            grf = grf + raised_cosine(t, j1, t1, self.impact.half_width_ratio * t1)
        params["impact_impulse_nskg"] = j1
        td = stance.touchdown_s
        return StepEstimate(
            model=self.name,
            touchdown_s=td,
            toeoff_s=stance.toeoff_s,
            step_time_s=step,
            t_s=td + t,
            grf_per_kg=grf,
            trunk_measured_mps2=prep.f_vertical_mps2,
            trunk_model_mps2=None,
            params=params,
            flags=flags,
            fit_time_s=time.perf_counter() - start,
            evaluate=interp_evaluator(td, t, grf),
        )


#: the settings of :class:`ImpactSettings`, as ``make_model`` takes them
IMPACT_KEYS: frozenset[str] = frozenset(
    {"impact_velocity_mps", "lower_limb_fraction", "trunk_prominence_bw", "trunk_cutoff_hz", "half_width_ratio"}
)

_I = ImpactSettings()
PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "impact_velocity_mps",
        _I.impact_velocity_mps,
        "clark_impulse, msd_impact: lower limb's vertical touch-down velocity the impact stops (m/s)",
        0.0,
        20.0,
    ),
    ParamSpec(
        "lower_limb_fraction",
        _I.lower_limb_fraction,
        "clark_impulse, msd_impact: lower limb's share of body mass (Clark et al. 2017)",
        0.0,
        0.5,
    ),
    ParamSpec(
        "trunk_prominence_bw",
        _I.trunk_prominence_bw,
        "clark_impulse, msd_impact: smallest trunk peak prominence (g) taken as an impact transient",
        0.0,
        10.0,
    ),
    ParamSpec(
        "half_width_ratio",
        _I.half_width_ratio,
        "clark_impulse, msd_impact: impact half-width over its peak time (Clark et al. 2017: 1)",
        0.1,
        1.0,
    ),
    ParamSpec(
        "trunk_cutoff_hz",
        _I.trunk_cutoff_hz,
        "clark_impulse, msd_impact: low-pass of the trunk signal before its transient is searched (Hz)",
        1.0,
        1000.0,
    ),
)


def _impact(settings: Mapping[str, Any]) -> ImpactSettings:
    return ImpactSettings(**{k: v for k, v in settings.items() if k in IMPACT_KEYS})


def _build_clark(**settings: Any) -> ClarkImpulseModel:
    return ClarkImpulseModel(impact=_impact(settings), preprocessing=Preprocessing.from_settings(settings))


def _build_msd_impact(**settings: Any) -> ClarkImpulseModel:
    msd = MSD.build(**{k: v for k, v in settings.items() if k not in IMPACT_KEYS})
    assert isinstance(msd, MsdModel)
    return ClarkImpulseModel(impact=_impact(settings), preprocessing=msd.preprocessing, body="msd", msd=msd)


def _impact_params(p: Mapping[str, Any]) -> dict[str, Any]:
    return {k: p[k] for k in IMPACT_KEYS}


CLARK_IMPULSE = ModelEntry(
    name="clark_impulse",
    build=_build_clark,
    settings=PREPROCESSING_KEYS | IMPACT_KEYS,
    params=PREPROCESSING_PARAMS + PARAMS,
    from_params=lambda p: preprocessing_settings(p) | _impact_params(p),
    variants=(Variant("clark_impulse (Clark 2017, impact time from the trunk)"),),
)

MSD_IMPACT = ModelEntry(
    name="msd_impact",
    build=_build_msd_impact,
    settings=FIT_KEYS | PREPROCESSING_KEYS | IMPACT_KEYS,
    params=PREPROCESSING_PARAMS + MSD_PARAMS + PARAMS,
    from_params=lambda p: msd_from_params(p) | _impact_params(p),
    check_params=msd_check_params,
    variants=(Variant("msd_impact (msd + Clark's impact impulse)"),),
)

__all__ = [
    "CLARK_IMPULSE",
    "IMPACT_KEYS",
    "MSD_IMPACT",
    "ClarkImpulseModel",
    "ImpactSettings",
    "raised_cosine",
    "trunk_impact_time",
]
