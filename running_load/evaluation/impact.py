"""Agreement on the impact: transient presence, impact peak and average loading rate.

One accumulator for the validation tables (:class:`~running_load.evaluation.scoring.ModelScore`)
and the streaming ``metrics.json`` (:class:`~running_load.evaluation.streaming.ReferenceScorer`),
so that both count the same way:

* transient presence: the estimate's ``has_impact_transient`` against the reference's, as a
  detection (precision, recall) and as plain agreement (share of stances where both say the same);
* impact peak: Bland-Altman over the stances where both curves have a transient (elsewhere one of
  the two has no impact peak to compare);
* average loading rate: each curve's own (to its impact peak, or to its active peak without a
  transient: what a user of either would read), over the stances where both are finite; MAPE and
  bias, and how many pairs were taken over different peaks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from running_load.evaluation.metrics import bland_altman, mape
from running_load.features.loading import StepFeatures


@dataclass
class ImpactAgreement:
    """Paired features of estimate and reference, accumulated stance by stance."""

    impact_est: list[float] = field(default_factory=list)
    impact_ref: list[float] = field(default_factory=list)
    lr_est: list[float] = field(default_factory=list)
    lr_ref: list[float] = field(default_factory=list)
    lr_basis_differs: int = 0
    both: int = 0
    est_only: int = 0
    ref_only: int = 0
    neither: int = 0

    def add(self, estimate: StepFeatures, reference: StepFeatures) -> None:
        """Add one matched stance."""
        e, r = estimate.has_impact_transient, reference.has_impact_transient
        if e and r:
            self.both += 1
            self.impact_est.append(estimate.impact_peak_bw)
            self.impact_ref.append(reference.impact_peak_bw)
        elif e:
            self.est_only += 1
        elif r:
            self.ref_only += 1
        else:
            self.neither += 1
        if math.isfinite(estimate.loading_rate_avg_bwps) and math.isfinite(reference.loading_rate_avg_bwps):
            self.lr_est.append(estimate.loading_rate_avg_bwps)
            self.lr_ref.append(reference.loading_rate_avg_bwps)
            self.lr_basis_differs += int(estimate.loading_rate_over_impact != reference.loading_rate_over_impact)

    def extend(self, other: ImpactAgreement) -> None:
        """Pool another accumulator's stances into this one."""
        for name in ("impact_est", "impact_ref", "lr_est", "lr_ref"):
            getattr(self, name).extend(getattr(other, name))
        for name in ("lr_basis_differs", "both", "est_only", "ref_only", "neither"):
            setattr(self, name, getattr(self, name) + getattr(other, name))

    @property
    def n(self) -> int:
        """Stances added."""
        return self.both + self.est_only + self.ref_only + self.neither

    def as_dict(self) -> dict[str, Any]:
        """The figures (NaN where there is nothing to compute them from).

        Keys: ``transient_precision``, ``transient_recall``, ``transient_agreement`` (0-1),
        ``n_transient_reference``, ``n_transient_estimate``; ``impact_peak_n_pairs``,
        ``impact_peak_bias_bw``, ``impact_peak_loa_low_bw``, ``impact_peak_loa_high_bw``;
        ``loading_rate_avg_n_pairs``, ``loading_rate_avg_mape`` (%), ``loading_rate_avg_bias_bwps``,
        ``loading_rate_avg_basis_differs`` (pairs taken to different peaks).
        """
        nan = math.nan
        n_est = self.both + self.est_only
        n_ref = self.both + self.ref_only
        ba = bland_altman(self.impact_est, self.impact_ref)
        lr_bias = float(np.mean(np.subtract(self.lr_est, self.lr_ref))) if self.lr_est else nan
        return {
            "transient_precision": self.both / n_est if n_est else nan,
            "transient_recall": self.both / n_ref if n_ref else nan,
            "transient_agreement": (self.both + self.neither) / self.n if self.n else nan,
            "n_transient_reference": n_ref,
            "n_transient_estimate": n_est,
            "impact_peak_n_pairs": self.both,
            "impact_peak_bias_bw": ba.bias if self.both else nan,
            "impact_peak_loa_low_bw": ba.loa_low,
            "impact_peak_loa_high_bw": ba.loa_high,
            "loading_rate_avg_n_pairs": len(self.lr_est),
            "loading_rate_avg_mape": mape(self.lr_est, self.lr_ref),
            "loading_rate_avg_bias_bwps": lr_bias,
            "loading_rate_avg_basis_differs": self.lr_basis_differs,
        }


__all__ = ["ImpactAgreement"]
