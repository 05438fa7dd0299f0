"""Agreement of an estimated force with a recorded one (the papers' analyses)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import StanceInputError
from running_load.signal.filters import FloatArray


@dataclass(frozen=True)
class StanceAgreement:
    """Waveform agreement over one stance.

    Attributes:
        rmse_bw: root mean squared error (BW).
        mse_nkg2: mean squared error ((N/kg)^2), the paper's figure.
    """

    rmse_bw: float
    mse_nkg2: float


def stance_agreement(estimate_per_kg: npt.ArrayLike, reference_per_kg: npt.ArrayLike) -> StanceAgreement:
    """Compare two force curves sampled at the same times (N/kg)."""
    e = np.asarray(estimate_per_kg, dtype=float)
    r = np.asarray(reference_per_kg, dtype=float)
    if e.shape != r.shape or e.size == 0:
        raise StanceInputError(f"estimate and reference must have the same non-empty shape, got {e.shape}, {r.shape}")
    mse = float(np.mean((e - r) ** 2))
    return StanceAgreement(rmse_bw=float(np.sqrt(mse)) / G, mse_nkg2=mse)


def percent_difference(estimate: npt.ArrayLike, reference: npt.ArrayLike) -> FloatArray:
    """``100 (estimate - reference) / reference``, element-wise."""
    e = np.asarray(estimate, dtype=float)
    r = np.asarray(reference, dtype=float)
    return 100.0 * (e - r) / r


def mape(estimate: npt.ArrayLike, reference: npt.ArrayLike) -> float:
    """Mean absolute percentage error (%), ignoring non-finite pairs."""
    d = np.abs(percent_difference(estimate, reference))
    d = d[np.isfinite(d)]
    return float(np.mean(d)) if d.size else float("nan")


@dataclass(frozen=True)
class BlandAltman:
    """Bland-Altman agreement of paired measurements.

    Attributes:
        n: number of finite pairs.
        bias: mean of ``estimate - reference``.
        sd: sample standard deviation of the differences.
        loa_low: lower 95 % limit of agreement, ``bias - 1.96 sd``.
        loa_high: upper 95 % limit of agreement, ``bias + 1.96 sd``.
    """

    n: int
    bias: float
    sd: float
    loa_low: float
    loa_high: float


def bland_altman(estimate: npt.ArrayLike, reference: npt.ArrayLike) -> BlandAltman:
    """Bland-Altman bias and 95 % limits of agreement (non-finite pairs ignored)."""
    e = np.asarray(estimate, dtype=float)
    r = np.asarray(reference, dtype=float)
    d = e - r
    d = d[np.isfinite(d)]
    if d.size < 2:
        return BlandAltman(int(d.size), float("nan"), float("nan"), float("nan"), float("nan"))
    bias = float(np.mean(d))
    sd = float(np.std(d, ddof=1))
    return BlandAltman(int(d.size), bias, sd, bias - 1.96 * sd, bias + 1.96 * sd)
