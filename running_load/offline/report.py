"""The offline report: per-step CSV, PNG plots, a coach's summary and, with a reference, metrics.json.

``metrics.json`` keys (reference contacts: reference force > 20 N; a detection matches a reference
when their touch-downs are within 20 ms):

* ``n_reference_stances``, ``n_detected_stances``: counts; ``stance_f1``: detection F1.
* ``touchdown_error_ms_median``, ``toeoff_error_ms_median``: median absolute event error (ms) of the
  matched stances; ``contact_time_mape``: mean absolute percentage error of contact time (%).
* ``grf_rmse_bw_median``, ``grf_rmse_bw_mean``: per matched stance, RMSE (BW) of the estimate against
  the reference over the reference contact; ``grf_mse_nkg2_mean``: the same as MSE in (N/kg)^2.
* ``whole_trial_rmse_bw``: RMSE (BW) over every reference sample from the first detected stance
  window's start to the last one's end, the estimate being zero outside detected stances.
* ``active_peak_mape`` (%), ``impulse_mape`` (%), ``impact_peak_bias_bw`` (BW): features of the
  estimate against the reference's, on the matched stances (the impact peak where both curves have a
  transient: without one there is no impact peak, ``running_load.features.loading``).
* the impact (``running_load.evaluation.impact``): ``transient_precision``, ``transient_recall``,
  ``transient_agreement`` (0-1: whether the estimate draws a transient where the reference has one),
  ``n_transient_reference``, ``n_transient_estimate``; ``impact_peak_n_pairs``,
  ``impact_peak_loa_low_bw``, ``impact_peak_loa_high_bw`` (95 % limits of agreement, BW);
  ``loading_rate_avg_n_pairs``, ``loading_rate_avg_mape`` (%), ``loading_rate_avg_bias_bwps``
  (each curve's own average loading rate, to its impact peak or, without a transient, to its active
  peak) and ``loading_rate_avg_basis_differs`` (pairs measured to different peaks).
* ``trunk_mse_mps2_mean``: mean squared trunk-acceleration residual of the fit ((m/s^2)^2).
* ``bland_altman``: per feature (``impact_peak_bw``, ``active_peak_bw``, ``impulse_bws``,
  ``contact_time_s``, ``loading_rate_avg_bwps``): ``n``, ``bias``, ``loa_low``, ``loa_high`` (estimate - reference).
* with each foot's force (``<reference>/left``, ``/right``, :mod:`running_load.evaluation.feet`):
  ``foot_label_accuracy`` (right of the labelled steps; ``null`` where the reference tells no foot, with the
  reason in ``foot_reference_note``), ``foot_label_coverage``, ``foot_labelled_steps``,
  ``n_foot_reference_contacts``, ``foot_reference_contacts_left`` / ``_right``.

Every JSON file the tools write is strict JSON: a figure that could not be computed is ``null``.
"""

from __future__ import annotations

import array
import csv
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from running_load.io import strict_json
from running_load.messages.encoding import SUMMARY_FIELDS, foot_letter
from running_load.evaluation.feet import FootScorer
from running_load.offline.provenance import provenance_md
from running_load.offline import report_plots
from running_load.offline.report_text import session_md, summary_md
from running_load.offline.reprocess import ReprocessResult, ReprocessSink
from running_load.pipeline.steps import StepResult, step_fields
from running_load.features.session import SessionSettings, SessionSummary
from running_load.evaluation.streaming import EvenlySpread, ReferenceScorer
from running_load.signal.stance import StanceFlag

#: per-step columns the plots and the summary draw (float64 arrays: ~80 bytes per step)
_COLUMNS = (
    "touchdown_s",
    "toeoff_s",
    "contact_time_s",
    "impact_peak_bw",
    "active_peak_bw",
    "impulse_bws",
    "step_frequency_hz",
    "loading_rate_avg_bwps",
    "active_peak_n",
    *(f"{f}_ci95_{end}" for f in ("contact_time_s", "active_peak_bw", "impulse_bws") for end in ("lo", "hi")),
)


class SessionReport(ReprocessSink):
    """steps.csv, plots, summary.md and metrics.json, built while the steps stream in.

    Memory does not grow with the recording beyond the per-step table above: the CSV is written
    row by row, at most :attr:`MAX_CURVES` force curves are kept for the picture (evenly spread
    over the session), and the reference goes through a :class:`ReferenceScorer`.

    Args:
        folder: the output folder (``steps.csv`` and ``report/`` go there).
        body_mass_kg: for newtons and the metrics (None: BW only, no metrics).
        reference: a reference force will be fed (:meth:`reference`).
        plots: write the PNG plots.
    """

    MAX_CURVES = 300
    wants_feet = True

    def __init__(
        self,
        folder: Path,
        body_mass_kg: float | None,
        reference: bool,
        plots: bool = True,
        session: SessionSettings | None = None,
    ) -> None:
        self.folder = folder
        #: the session's figures (session.json, the summary's session page), as the live node's ``session``
        self.session = SessionSummary(session or SessionSettings())
        # (touch-down, cumulative impulse, cumulative bone-loading index) of the running steps, for the plot
        self.session_series: dict[str, array.array] = {
            c: array.array("d") for c in ("touchdown_s", "impulse_bws", "bone_loading_index")
        }
        self.body_mass_kg = body_mass_kg
        self.plots = plots
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "report").mkdir(exist_ok=True)
        self._csv_fh = open(folder / "steps.csv", "w", newline="")
        self._csv = csv.writer(self._csv_fh)
        self._csv.writerow(["step", "touchdown_s", "foot", *SUMMARY_FIELDS, "error"])
        self.table: dict[str, array.array] = {c: array.array("d") for c in _COLUMNS}
        self.n_steps = 0
        self.n_failed = 0  # steps without an estimate
        self.n_fit_failed = 0  # steps whose flags carry FIT_FAILED (with or without an estimate)
        self.n_implausible = 0  # estimated, flagged IMPLAUSIBLE: left out of the summary
        self.first_error = ""
        #: where the body mass comes from when it was not given (said in summary.md)
        self.mass_note = ""
        #: a progress bar (tqdm's) that hears the IMU messages read, or None
        self.progress_bar: Any = None
        #: how the run was made (:func:`running_load.offline.provenance.provenance`): provenance.json and summary.md
        self.provenance: dict[str, Any] | None = None
        # (ms from touch-down, BW, step index) of an evenly spread subset, for grf_steps.png
        self.curves: EvenlySpread[tuple[np.ndarray, np.ndarray, int]] = EvenlySpread(self.MAX_CURVES)
        self.scorer = ReferenceScorer(body_mass_kg) if reference and body_mass_kg is not None else None
        self.feet = FootScorer() if self.scorer is not None else None
        self.n_rhythm_untrusted = 0
        self.feet_count = {"L": 0, "R": 0, "": 0}

    def step(self, step: StepResult) -> None:
        """Take one step, in time order: a CSV row, a table row, maybe a curve, the scorer."""
        self.n_steps += 1
        s = step
        if s.flags & StanceFlag.FIT_FAILED:
            self.n_fit_failed += 1
        if s.features is None or s.estimate is None:
            self.n_failed += 1
            self.first_error = self.first_error or s.error
            self._csv.writerow([
                self.n_steps,
                f"{s.stance.touchdown_s:.6f}",
                foot_letter(s.stance),
                *([""] * len(SUMMARY_FIELDS)),
                s.error,
            ])
        elif s.flags & StanceFlag.IMPLAUSIBLE:
            # in steps.csv with its flag, out of the table, the curves and the summary
            self.n_implausible += 1
            row = dict(zip(*s.summary))
            self._csv.writerow([
                self.n_steps,
                f"{s.stance.touchdown_s:.6f}",
                foot_letter(s.stance),
                *(_fmt(row[n]) for n in SUMMARY_FIELDS),
                "implausible",
            ])
        else:
            row = dict(zip(*s.summary))
            self._csv.writerow([
                self.n_steps,
                f"{s.stance.touchdown_s:.6f}",
                foot_letter(s.stance),
                *(_fmt(row[n]) for n in SUMMARY_FIELDS),
                "",
            ])
            f = s.features
            for c, v in zip(
                _COLUMNS,
                (
                    s.stance.touchdown_s,
                    s.stance.toeoff_s,
                    f.contact_time_s,
                    f.impact_peak_bw,
                    f.active_peak_bw,
                    f.impulse_bws,
                    f.step_frequency_hz,
                    f.loading_rate_avg_bwps,
                    f.active_peak_n,
                    *(getattr(s.metrics, c, math.nan) for c in _COLUMNS[9:]),
                ),
            ):
                self.table[c].append(float(v))
            k = len(self.table["touchdown_s"]) - 1
            est = s.estimate
            self.curves.offer(lambda: ((est.t_s - s.stance.touchdown_s) * 1e3, np.asarray(est.grf_bw), k))
        fields = step_fields(s)
        if fields is not None and self.session.add(s.stance.touchdown_s, fields):
            fig = self.session.figures_cumulative()
            for c, v in zip(self.session_series, (s.stance.touchdown_s, *fig)):
                self.session_series[c].append(v)
        if s.stance.extra.get("rhythm_trusted", math.nan) == 0.0:
            self.n_rhythm_untrusted += 1
        self.feet_count[foot_letter(s.stance)] += 1
        if self.scorer is not None:
            self.scorer.add_step(step)
        if self.feet is not None and s.estimate is not None:
            self.feet.add_step(s.stance.touchdown_s, foot_letter(s.stance))

    def foot_reference(self, foot: str, t_s: float, force_n: float) -> None:
        """One sample of one foot's force (``L``/``R``, a split plate), for the foot-label agreement."""
        if self.feet is not None:
            self.feet.add_reference(foot, t_s, force_n)

    def reference(self, t_s: float, force_n: float) -> None:
        """One reference force sample (sensor stamp, N), in bag order."""
        if self.scorer is not None:
            self.scorer.add_reference(t_s, force_n)

    def contact_times(self) -> list[float]:
        """The contact times of the estimated, plausible steps so far (s)."""
        return list(self.table["contact_time_s"])

    def messages_read(self, n: int) -> None:
        """``n`` more IMU messages were read: the progress bar moves."""
        if self.progress_bar is not None:
            self.progress_bar.update(n)

    def stream_time(self, imu_stamp_s: float) -> None:
        """The IMU stream has reached this stamp."""
        if self.scorer is not None:
            self.scorer.progress(imu_stamp_s)

    def close(self) -> None:
        """Close steps.csv (also on failure)."""
        if not self._csv_fh.closed:
            self._csv_fh.close()

    def finish(self, result: ReprocessResult, model_name: str, source: str) -> dict[str, Any] | None:
        """Write the plots, metrics.json and summary.md; return the metrics (None without them).

        The plots take most of this: where the platform forks, the reference and session plots
        are drawn in a child process while this one draws the per-step plots and writes the text
        files (:class:`PlotsAside`).
        """
        self.close()
        rep = self.folder / "report"
        col = {c: np.frombuffer(a, dtype=float) if len(a) else np.empty(0) for c, a in self.table.items()}
        metrics = None
        if self.scorer is not None:
            metrics = self.scorer.finish()
            _add_reference_columns(self.folder / "steps.csv", self.scorer.step_reference)
            if self.feet is not None:
                metrics.update(self.feet.finish())
            if self.scorer.out_of_order:
                result.counters["reference_out_of_order"] = self.scorer.out_of_order
            (self.folder / "metrics.json").write_text(strict_json.dumps(metrics, indent=2) + "\n")
        series = {c: np.frombuffer(a, dtype=float) for c, a in self.session_series.items()}
        aside = report_plots.PlotsAside(self._other_plots, rep, series, col) if self.plots else None
        try:
            if self.plots:
                self._step_plots(rep, col)
            summary_md(result, col, self, rep / "summary.md", model_name, source, metrics)
            (self.folder / "session.json").write_text(strict_json.dumps(self.session.as_json(), indent=2) + "\n")
            with open(rep / "summary.md", "a") as fh:
                fh.write("\n".join(session_md(self.session, self.plots)) + "\n")
            if self.provenance is not None:
                (self.folder / "provenance.json").write_text(strict_json.dumps(self.provenance, indent=2) + "\n")
                with open(rep / "summary.md", "a") as fh:
                    fh.write("\n".join(provenance_md(self.provenance)) + "\n")
        finally:
            if aside is not None:
                aside.join()
        return metrics

    def _step_plots(self, rep: Path, col: dict[str, np.ndarray]) -> None:
        """grf_steps.png, loads_over_time.png, contact_cadence.png."""
        report_plots.step_plots(rep, col, self.curves.items)

    def _other_plots(self, rep: Path, series: dict[str, np.ndarray], col: dict[str, np.ndarray]) -> None:
        """overlay.png and bland_altman.png (with a reference), the session's three plots."""
        plt = report_plots.pyplot()
        if self.scorer is not None:
            report_plots.reference_plots(self.scorer, rep, plt)
        if self.session.steps:
            report_plots.session_plots(plt, rep, self.session, series, col)


#: the matched reference contact's columns that steps.csv gets with a reference (empty: no match)
REFERENCE_COLUMNS = ("ref_touchdown_s", "ref_toeoff_s", "ref_contact_time_s", "ref_active_peak_bw", "ref_impulse_bws")


def _add_reference_columns(path: Path, by_touchdown: dict[float, tuple[float, ...]]) -> None:
    """Append :data:`REFERENCE_COLUMNS` to each row of steps.csv, by the step's touch-down (rewritten in place)."""
    refs = {f"{td:.6f}": values for td, values in by_touchdown.items()}
    tmp = path.with_name(path.name + ".tmp")
    with open(path, newline="") as src, open(tmp, "w", newline="") as dst:
        reader, writer = csv.reader(src), csv.writer(dst)
        writer.writerow([*next(reader), *REFERENCE_COLUMNS])
        for row in reader:
            values = refs.get(row[1])
            if values is None:
                writer.writerow([*row, *[""] * len(REFERENCE_COLUMNS)])
            else:
                td, to, *rest = values  # stamps as the touch-down column, to the microsecond
                writer.writerow([*row, f"{td:.6f}", f"{to:.6f}", *(_fmt(v) for v in rest)])
    os.replace(tmp, path)


def write_report(
    result: ReprocessResult, folder: Path, body_mass_kg: float | None, model_name: str, source: str, plots: bool = True
) -> dict[str, Any] | None:
    """The report of a result held in memory (``reprocess`` without a sink): the same files."""
    report = SessionReport(folder, body_mass_kg, result.reference_t_s is not None, plots)
    try:
        for step in result.steps:
            report.step(step)
        if result.reference_t_s is not None and result.reference_force_n is not None:
            for t, f in zip(result.reference_t_s.tolist(), result.reference_force_n.tolist()):
                report.reference(t, f)
        report.stream_time(math.inf)
        return report.finish(result, model_name, source)
    finally:
        report.close()


def _fmt(v: float) -> str:
    return "" if not math.isfinite(v) else f"{v:.6g}"
