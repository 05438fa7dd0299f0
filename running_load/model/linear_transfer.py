"""``linear_transfer``: a data-driven comparison model, calibrated per athlete.

The vertical GRF per body mass at each stance sample is a linear function of

* the trunk's vertical specific force around that sample: a FIR filter of ``2 K + 1`` taps on
  the low-passed signal minus ``g`` (``K = half_taps`` grid steps each side, zero phase);
* the athlete's mean stance shape in normalised stance time: ``H`` sine harmonics
  ``g sin(k pi t / t_c)``, once as they are and once times ``T_step / t_c`` (the average force
  over the stance in units of ``g``, which the impulse balance ``int GRF dt = M g T_step`` ties
  to the duty factor);
* a constant.

Its coefficients come from a ridge regression on one force-plate session
(:func:`fit_linear_transfer`, used by ``calibrate_athlete``). The shape terms carry the part of
the stance's shape that the FIR alone misses on unseen trials (``lab/results/validation.md``
scores both). Without a step time (the first step of a bout) the calibration's median
``T_step / t_c`` is used and the stance is flagged ``NO_STEP_TIME``.

The impulse check: every estimate reports ``impulse_ratio`` (its impulse over ``g T_step``);
``balance_impulse`` rescales each step to a ratio of 1, which lowers the impulse error but raises
the active-peak error (``lab/results/validation.md``), so it is off by default.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.signal

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import SettingsError, StanceInputError
from running_load.model.base import PREPROCESSING_KEYS, ModelEntry, Preprocessing, StepEstimate
from running_load.parameters import CALIBRATION, ParamSpec
from running_load.signal.filters import FloatArray, lowpass_sos
from running_load.signal.stance import Stance, StanceFlag, check_stance_samples


def n_coefficients(half_taps: int, harmonics: int) -> int:
    """Coefficient count of a model with these sizes: taps, two shape sets, a constant."""
    return 2 * int(half_taps) + 1 + 2 * int(harmonics) + 1


@dataclass(frozen=True)
class TransferDesign:
    """The regressors of one stance.

    Attributes:
        t_s: times from touch-down of the rows (s), on the grid, the last one at toe-off.
        matrix: regressors, shape ``(len(t_s), n_coefficients)``.
        step_ratio: ``T_step / t_c`` used (the stance's own or nominal).
        measured_step: whether the stance had its own step time.
        trunk_mps2: the low-passed specific force at ``t_s`` (m/s^2).
    """

    t_s: FloatArray
    matrix: FloatArray
    step_ratio: float
    measured_step: bool
    trunk_mps2: FloatArray


@dataclass
class LinearTransferModel:
    """Per-athlete linear transfer from the trunk signal to the GRF.

    Attributes:
        coefficients: ``n_coefficients(half_taps, harmonics)`` values (from a calibration).
        half_taps: FIR taps on each side of a sample.
        harmonics: sine harmonics of the stance shape.
        step_ratio_nominal: ``T_step / t_c`` used when a stance has no step time.
        balance_impulse: rescale each step to ``int GRF dt = M g T_step``.
        cutoff_hz: zero-phase low-pass of the trunk signal (Hz).
        grid_rate_hz: rate the coefficients were fitted at (Hz).
        filter_order: Butterworth order (doubled by the zero-phase pass).
        preprocessing: the shared stance checks and the signal's cut-off (Hz) and grid rate
            (the rate the coefficients were fitted at, Hz); its own filter is ``filter_order``.
    """

    coefficients: tuple[float, ...]
    half_taps: int = 10
    harmonics: int = 6
    step_ratio_nominal: float = 2.5
    balance_impulse: bool = False
    filter_order: int = 2
    preprocessing: Preprocessing = field(default_factory=Preprocessing)
    name: str = field(default="linear_transfer", init=False)

    def __post_init__(self) -> None:
        if int(self.half_taps) < 0 or int(self.harmonics) < 0:
            raise SettingsError(f"half_taps and harmonics must be >= 0, got {self.half_taps}, {self.harmonics}")
        want = n_coefficients(self.half_taps, self.harmonics)
        coef = np.asarray(self.coefficients, dtype=float)
        if coef.shape != (want,):
            raise SettingsError(
                f"linear_transfer needs {want} coefficients for half_taps={self.half_taps}, "
                f"harmonics={self.harmonics}; got {coef.size} (calibrate with calibrate_athlete)"
            )
        if not np.all(np.isfinite(coef)):
            raise SettingsError("linear_transfer coefficients must all be finite")
        if not (np.isfinite(self.step_ratio_nominal) and self.step_ratio_nominal > 1.0):
            raise SettingsError(
                f"step_ratio_nominal must be > 1 (a step is longer than its contact), got {self.step_ratio_nominal!r}"
            )
        self._coef = coef

    def design(self, stance: Stance) -> TransferDesign:
        """The regressors of a stance (raises :class:`StanceInputError` on unusable input)."""
        pre = self.preprocessing
        return transfer_design(
            stance,
            self.half_taps,
            self.harmonics,
            self.step_ratio_nominal,
            pre.cutoff_hz,
            pre.grid_rate_hz,
            self.filter_order,
            pre.min_contact_s,
            pre.min_samples,
        )

    def estimate(self, stance: Stance) -> StepEstimate:
        """The force of one stance (raises :class:`StanceInputError` on unusable input)."""
        start = time.perf_counter()
        self.preprocessing.check_saturation(stance)
        d = self.design(stance)
        force = np.maximum(d.matrix @ self._coef, 0.0)
        step = stance.balance_period_s if d.measured_step else None
        impulse = float(np.trapezoid(force, d.t_s))
        expected = G * d.step_ratio * stance.contact_time_s
        if impulse <= 0:
            raise StanceInputError(
                "linear_transfer predicts no positive force over the stance; the signal is not a running contact"
            )
        ratio = impulse / expected
        if self.balance_impulse and step is not None:
            force = force / ratio
        flags = stance.flags | (StanceFlag.NONE if d.measured_step else StanceFlag.NO_STEP_TIME)
        params = {"impulse_ratio": ratio, "step_ratio": d.step_ratio}
        return StepEstimate.without_trunk_model(
            self.name, stance, step, d.t_s, force, d.trunk_mps2, params, flags, start
        )


def transfer_design(
    stance: Stance,
    half_taps: int,
    harmonics: int,
    step_ratio_nominal: float,
    cutoff_hz: float,
    grid_rate_hz: float,
    filter_order: int = 2,
    min_contact_s: float = 0.06,
    min_samples: int = 8,
) -> TransferDesign:
    """Resample a stance on a grid anchored at touch-down and build its regressors.

    The FIR reaches ``half_taps`` grid steps beyond the contact; where the stance window holds
    no samples there (the detector pads 40 ms before touch-down), the edge sample is held.
    """
    check_stance_samples(stance, min_contact_s, min_samples)
    t = np.asarray(stance.t_s, dtype=float)
    f = np.asarray(stance.f_vertical_mps2, dtype=float)
    dt = 1.0 / grid_rate_hz
    tc = stance.contact_time_s
    k = int(half_taps)
    n_in = int(np.floor(tc / dt + 1e-9)) + 1
    rel = np.append(dt * np.arange(n_in), tc) if tc - dt * (n_in - 1) > 1e-9 else dt * np.arange(n_in)
    lo = int(np.floor((t[0] - stance.touchdown_s) / dt))
    hi = int(np.ceil((t[-1] - stance.touchdown_s) / dt))
    lo, hi = min(lo, -k), max(hi, n_in + k)
    grid_rel = dt * np.arange(lo, hi + 1)
    fg = np.interp(stance.touchdown_s + grid_rel, t, f)
    if cutoff_hz < 0.5 * grid_rate_hz and len(fg) > 3 * (2 * filter_order + 1):
        fg = scipy.signal.sosfiltfilt(lowpass_sos(int(filter_order), float(cutoff_hz), float(grid_rate_hz)), fg)
    x = fg - G
    pos = (rel / dt) - lo  # fractional index of each row in the window grid
    cols = []
    for j in range(-k, k + 1):
        cols.append(np.interp(pos + j, np.arange(len(x)), x))
    s = rel / tc
    period = stance.balance_period_s
    measured = period is not None and period > tc
    ratio = float(period / tc) if measured else float(step_ratio_nominal)
    shape = [G * np.sin((h + 1) * np.pi * s) for h in range(int(harmonics))]
    cols += shape + [ratio * c for c in shape] + [np.ones_like(s)]
    trunk = np.interp(pos, np.arange(len(fg)), fg)
    return TransferDesign(
        t_s=rel, matrix=np.stack(cols, axis=1), step_ratio=ratio, measured_step=measured, trunk_mps2=trunk
    )


@dataclass(frozen=True)
class TransferFit:
    """Outcome of :func:`fit_linear_transfer`.

    Attributes:
        coefficients: the fitted coefficients.
        step_ratio_nominal: median ``T_step / t_c`` of the training stances.
        n_stances: stances used.
        train_rmse_bw: RMS error over the training samples (BW).
    """

    coefficients: tuple[float, ...]
    step_ratio_nominal: float
    n_stances: int
    train_rmse_bw: float


def fit_linear_transfer(
    stances: Sequence[Stance],
    forces_per_kg: Sequence[tuple[FloatArray, FloatArray]],
    half_taps: int = 10,
    harmonics: int = 6,
    ridge: float = 1e-4,
    cutoff_hz: float = 10.0,
    grid_rate_hz: float = 250.0,
) -> TransferFit:
    """Ridge regression of the reference force on the regressors, over calibration stances.

    Args:
        stances: the calibration stances (the detector's or the force's events).
        forces_per_kg: per stance, ``(t_from_touchdown_s, force_per_kg)`` of the reference force.
        half_taps / harmonics: model sizes.
        ridge: ridge penalty per sample on standardised columns (the constant is not penalised).
        cutoff_hz / grid_rate_hz: signal preparation, kept in the model.

    Raises:
        SettingsError: fewer than 10 stances, or mismatched inputs.
    """
    if len(stances) != len(forces_per_kg):
        raise SettingsError(f"{len(stances)} stances but {len(forces_per_kg)} reference forces")
    if len(stances) < 10:
        raise SettingsError(f"linear_transfer needs at least 10 calibration stances, got {len(stances)}")
    if not (np.isfinite(ridge) and ridge >= 0):
        raise SettingsError(f"ridge must be finite and >= 0, got {ridge!r}")
    ratios = [
        s.balance_period_s / s.contact_time_s
        for s in stances
        if s.balance_period_s and s.balance_period_s > s.contact_time_s
    ]
    nominal = float(np.median(ratios)) if ratios else 2.5
    rows, targets = [], []
    for stance, (t_ref, f_ref) in zip(stances, forces_per_kg):
        d = transfer_design(stance, half_taps, harmonics, nominal, cutoff_hz, grid_rate_hz)
        rows.append(d.matrix)
        targets.append(np.interp(d.t_s, t_ref, f_ref, left=0.0, right=0.0))
    x = np.vstack(rows)
    y = np.concatenate(targets)
    scale = np.sqrt(np.mean(x * x, axis=0))
    scale[scale == 0] = 1.0
    xs = x / scale
    penalty = ridge * len(y) * np.ones(x.shape[1])
    penalty[-1] = 0.0
    coef = np.linalg.solve(xs.T @ xs + np.diag(penalty), xs.T @ y) / scale
    rmse = float(np.sqrt(np.mean((x @ coef - y) ** 2)) / G)
    return TransferFit(tuple(float(c) for c in coef), nominal, len(stances), rmse)


#: the settings that ``make_model("linear_transfer", ...)`` accepts besides the preparation's
LT_KEYS: frozenset[str] = frozenset({"coefficients", "half_taps", "harmonics", "step_ratio_nominal", "balance_impulse"})


def _build(**settings: Any) -> LinearTransferModel:
    if "coefficients" not in settings:
        raise SettingsError("linear_transfer needs the coefficients of a calibration (calibrate_athlete)")
    own = {k: v for k, v in settings.items() if k in LT_KEYS}
    return LinearTransferModel(**own, preprocessing=Preprocessing.from_settings(settings))


PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "lt_coefficients",
        (),
        "linear_transfer: coefficients from calibrate_athlete (empty: not calibrated)",
        tier=CALIBRATION,
    ),
    ParamSpec("lt_half_taps", 10, "linear_transfer: FIR taps on each side of a sample", 0, 200, tier=CALIBRATION),
    ParamSpec("lt_harmonics", 6, "linear_transfer: sine harmonics of the stance shape", 0, 50, tier=CALIBRATION),
    ParamSpec(
        "lt_step_ratio_nominal",
        2.5,
        "linear_transfer: step time over contact time when no step time is known",
        1.01,
        20.0,
        tier=CALIBRATION,
    ),
    ParamSpec("lt_balance_impulse", False, "linear_transfer: rescale each step so its impulse balances body weight"),
    ParamSpec("lt_cutoff_hz", 10.0, "linear_transfer: zero-phase low-pass of the trunk signal", 1.0, 100.0, unit="Hz"),
    ParamSpec(
        "lt_grid_rate_hz",
        250.0,
        "linear_transfer: rate the coefficients were fitted at",
        20.0,
        2000.0,
        unit="Hz",
        tier=CALIBRATION,
    ),
)


def from_params(p: Mapping[str, Any]) -> dict[str, Any]:
    """The builder's settings from checked parameter values (a calibration's coefficients needed)."""
    if not p["lt_coefficients"]:
        raise SettingsError("model linear_transfer needs lt_coefficients: load an athlete file from calibrate_athlete")
    return {
        "coefficients": p["lt_coefficients"],
        "half_taps": p["lt_half_taps"],
        "harmonics": p["lt_harmonics"],
        "step_ratio_nominal": p["lt_step_ratio_nominal"],
        "balance_impulse": p["lt_balance_impulse"],
        "cutoff_hz": p["lt_cutoff_hz"],
        "grid_rate_hz": p["lt_grid_rate_hz"],
    }


LINEAR_TRANSFER = ModelEntry(
    name="linear_transfer",
    build=_build,
    settings=LT_KEYS | PREPROCESSING_KEYS,
    params=PARAMS,
    from_params=from_params,
    calibrated=True,
    # the default sizes with only the constant: a flat g over the contact (the contract test's instance)
    example_params={"lt_coefficients": (0.0,) * (n_coefficients(10, 6) - 1) + (G,)},
)


__all__ = [
    "LINEAR_TRANSFER",
    "LinearTransferModel",
    "TransferDesign",
    "TransferFit",
    "fit_linear_transfer",
    "n_coefficients",
    "transfer_design",
]
