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
import sys
from pathlib import Path
from typing import Any

import numpy as np

from running_load.io import strict_json
from running_load.messages.encoding import SUMMARY_FIELDS, foot_letter
from running_load.evaluation.feet import FootScorer
from running_load.evaluation.metrics import bland_altman
from running_load.pipeline.fit_pool import can_fork_helpers, child_of
from running_load.offline.provenance import provenance_md
from running_load.offline.reprocess import ReprocessResult, ReprocessSink
from running_load.pipeline.steps import PLAUSIBLE, StepResult, fit_flag_text, step_fields
from running_load.features.session import BALANCE_FEATURES, BONE_LOADING_EXPONENT, SessionSettings, SessionSummary
from running_load.evaluation.streaming import EvenlySpread, ReferenceScorer
from running_load.segmentation.settings import G_CONVERTED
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
        files (:class:`_PlotsAside`).
        """
        self.close()
        rep = self.folder / "report"
        col = {c: np.frombuffer(a, dtype=float) if len(a) else np.empty(0) for c, a in self.table.items()}
        metrics = None
        if self.scorer is not None:
            metrics = self.scorer.finish()
            if self.feet is not None:
                metrics.update(self.feet.finish())
            if self.scorer.out_of_order:
                result.counters["reference_out_of_order"] = self.scorer.out_of_order
            (self.folder / "metrics.json").write_text(strict_json.dumps(metrics, indent=2) + "\n")
        series = {c: np.frombuffer(a, dtype=float) for c, a in self.session_series.items()}
        aside = _PlotsAside(self._other_plots, rep, series, col) if self.plots else None
        try:
            if self.plots:
                self._step_plots(rep, col)
            _summary_md(result, col, self, rep / "summary.md", model_name, source, metrics)
            (self.folder / "session.json").write_text(strict_json.dumps(self.session.as_json(), indent=2) + "\n")
            with open(rep / "summary.md", "a") as fh:
                fh.write("\n".join(_session_md(self.session, self.plots)) + "\n")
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
        plt = _pyplot()
        n_ok = len(col["touchdown_s"])
        fig, ax = plt.subplots(figsize=(8.5, 4.5))
        cmap = plt.get_cmap("viridis")
        norm = plt.Normalize(vmin=1, vmax=max(n_ok, 2))
        # the curves as one collection: it builds and draws far faster than one line artist per
        # curve, with the same lines and colours
        curves = self.curves.items
        if curves:
            from matplotlib.collections import LineCollection

            segments = [np.column_stack([t_ms, bw]) for t_ms, bw, _ in curves]
            colors = [cmap(norm(k + 1)) for _, _, k in curves]
            ax.add_collection(LineCollection(segments, colors=colors, linewidths=0.8, alpha=0.6))
            ax.autoscale_view()
        kept = len(self.curves.items)
        shown = f"{n_ok} steps" if kept == n_ok else f"{kept} of {n_ok} steps, evenly spread"
        ax.set(
            xlabel="time from touch-down (ms)",
            ylabel="vertical GRF (BW)",
            title=f"every step's estimated force ({shown})",
        )
        fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="step number (session order)")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(rep / "grf_steps.png", dpi=110)
        plt.close(fig)
        if n_ok:
            t = (col["touchdown_s"] - col["touchdown_s"][0]) / 60.0
            _two_panels(
                plt,
                rep / "loads_over_time.png",
                t,
                [("impact peak", col["impact_peak_bw"]), ("active peak", col["active_peak_bw"])],
                "peak (BW)",
                [("impulse", col["impulse_bws"])],
                "stance impulse (BW s)",
            )
            _two_panels(
                plt,
                rep / "contact_cadence.png",
                t,
                [("contact time", col["contact_time_s"] * 1e3)],
                "contact time (ms)",
                [("cadence", 60.0 * col["step_frequency_hz"])],
                "cadence (steps/min)",
            )

    def _other_plots(self, rep: Path, series: dict[str, np.ndarray], col: dict[str, np.ndarray]) -> None:
        """overlay.png and bland_altman.png (with a reference), the session's three plots."""
        plt = _pyplot()
        if self.scorer is not None:
            _reference_plots(self.scorer, rep, plt)
        if self.session.steps:
            _session_plots(plt, rep, self.session, series, col)


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


#: draw part of the plots in a forked child (False: all here, for a test that inspects the figures)
PLOTS_ASIDE = True


class _PlotsAside:
    """Run ``draw(*args)`` in a forked child process (or here, where this process may not fork one).

    Why: a report's plots are independent of each other and a sizeable share of a session's
    reprocessing; split over two processes they take less wall-clock time
    (``lab/benchmarks/bench_reprocess.py`` times it). The child inherits the report's data (nothing
    is pickled) and only writes PNG files; its failure is raised here, with its message, by
    :meth:`join`.
    """

    def __init__(self, draw: Any, *args: Any) -> None:
        import multiprocessing

        self._proc = None
        self._conn = None
        if not (PLOTS_ASIDE and can_fork_helpers()):
            draw(*args)
            return
        ctx = multiprocessing.get_context("fork")
        self._conn, child_conn = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_draw_in_child, args=(child_conn, os.getpid(), draw, args), daemon=True)
        self._proc.start()
        child_conn.close()

    def join(self) -> None:
        """Wait for the child; raise its error, if it had one."""
        if self._proc is None:
            return
        error = ""
        try:
            error = self._conn.recv()
        except EOFError:
            error = "it ended without a word"
        self._proc.join()
        self._conn.close()
        code, self._proc = self._proc.exitcode, None
        if error or code:
            raise RuntimeError(f"drawing the report's plots failed in their process (exit code {code}): {error}")


def _draw_in_child(conn: Any, parent_pid: int, draw: Any, args: tuple) -> None:
    child_of(parent_pid)
    try:
        draw(*args)
    except BaseException as exc:  # everything goes back to the parent, which raises it (no traceback here)
        conn.send(f"{type(exc).__name__}: {exc}")
        sys.exit(1)
    conn.send("")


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


def _two_panels(plt, path: Path, t: np.ndarray, top: list, top_label: str, bottom: list, bottom_label: str) -> None:
    """Two stacked per-step panels over session time (``t`` in minutes); each series is (label, values).

    Every series has a colour of its own across both panels, so that a legend names one series only.
    """
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    k = 0
    for a, series, label in ((ax[0], top, top_label), (ax[1], bottom, bottom_label)):
        for name, values in series:
            a.plot(t, values, ".", label=name, color=f"C{k}")
            k += 1
        a.set(ylabel=label)
        a.grid(alpha=0.3)
        if len(series) > 1:
            a.legend()
    ax[1].set(xlabel="session time (min)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: the features' names in the reports, with their units
FEATURE_NAMES = {
    "impact_peak_bw": ("impact peak", "BW"),
    "active_peak_bw": ("active peak", "BW"),
    "impulse_bws": ("stance impulse", "BW s"),
    "contact_time_s": ("contact time", "s"),
    "loading_rate_avg_bwps": ("average loading rate", "BW/s"),
}
OVERLAY_PANELS = 12


def _reference_plots(scorer: ReferenceScorer, rep: Path, plt) -> None:
    overlays = scorer.overlays.items
    n_matched = len(scorer.est_features["contact_time_s"])
    show = overlays[:: max(1, len(overlays) // OVERLAY_PANELS)][:OVERLAY_PANELS]
    if show:
        cols = min(len(show), 6)
        rows = -(-len(show) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.6 * rows + 0.6), sharey=True, squeeze=False)
        for ax, (t_ms, measured_bw, estimated_bw) in zip(axes.flat, show):
            ax.plot(t_ms, measured_bw, "k", label="measured")
            ax.plot(t_ms, estimated_bw, "C3", label="estimated")
            ax.grid(alpha=0.3)
        for ax in axes.flat[len(show) :]:
            ax.set_visible(False)
        for ax in axes.flat[: len(show)]:
            ax.set(xlabel="ms from touch-down")
        for row in axes:
            row[0].set(ylabel="GRF (BW)")
        axes[0][0].legend(fontsize=7)
        fig.suptitle(
            f"measured and estimated vertical force: {len(show)} of {n_matched} matched stances, evenly spread"
        )
        fig.tight_layout()
        fig.savefig(rep / "overlay.png", dpi=110)
        plt.close(fig)
    keys = [k for k in FEATURE_NAMES if len(scorer.est_features.get(k, ())) >= 2]
    if not keys:
        return
    fig, axes = plt.subplots(1, len(keys), figsize=(3.6 * len(keys), 3.8), squeeze=False)
    for ax, key in zip(axes[0], keys):
        name, unit = FEATURE_NAMES[key]
        e, r = np.asarray(scorer.est_features[key]), np.asarray(scorer.ref_features[key])
        mean, diff = (e + r) / 2, e - r
        b = bland_altman(e, r)
        ax.plot(mean, diff, ".", label="one stance")
        ax.axhline(b.bias, color="k", ls="-", lw=0.9, label=f"bias {b.bias:+.3g} {unit}")
        ax.axhline(b.loa_low, color="k", ls="--", lw=0.8, label=f"95 % limits {b.loa_low:+.3g} / {b.loa_high:+.3g}")
        ax.axhline(b.loa_high, color="k", ls="--", lw=0.8)
        ax.set(title=name, xlabel=f"mean of the two ({unit})", ylabel=f"estimated - measured ({unit})")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"Bland-Altman: estimate against the force plate on {len(scorer.est_features[keys[0]])} matched stances"
    )
    fig.tight_layout()
    fig.savefig(rep / "bland_altman.png", dpi=110)
    plt.close(fig)


def _num(value: float, spec: str, unit: str = "") -> str:
    """A number for a text report: 'n/a' where it is not known (never nan or None)."""
    if value is None or not math.isfinite(value):
        return "n/a"
    return f"{value:{spec}}{unit}"


def _summary_md(
    result, col: dict[str, np.ndarray], report: SessionReport, path: Path, model_name: str, source: str, metrics
) -> None:
    mass = report.body_mass_kg
    lines = [f"# Running load: {source}", ""]
    n = len(col["touchdown_s"])
    mass_text = (
        f", {report.mass_note}."
        if report.mass_note and mass
        else f", body mass {mass:.1f} kg." if mass else " (no body mass: loads in body weights only)."
    )
    if report.n_implausible:
        limits = ", ".join(f"{FEATURE_NAMES.get(k, (k, ''))[0]} {lo:g}-{hi:g}" for k, (lo, hi) in PLAUSIBLE.items())
        implausible = (
            f"{report.n_implausible} step(s) flagged implausible (flag 64: a feature outside {limits}) are "
            "left out of every figure below (they are in steps.csv)."
        )
    else:
        implausible = ""
    if not n:
        lines += ["No running step was found in this recording." + (f" {implausible}" if implausible else ""), ""]
    else:
        dur = col["toeoff_s"][-1] - col["touchdown_s"][0]
        step_f = col["step_frequency_hz"][np.isfinite(col["step_frequency_hz"])]
        third = max(1, n // 3)

        def m(name: str, part: slice = slice(None), scale: float = 1.0, spec: str = ".2f") -> str:
            values = col[name][part]
            values = values[np.isfinite(values)]
            return _num(float(np.mean(values)) * scale, spec) if len(values) else "n/a"

        first, last = slice(None, third), slice(n - third, None)
        n_transient = int(np.sum(np.isfinite(col["impact_peak_bw"])))  # NaN without a transient
        # one basis for the mean loading rate: a rate to the impact peak is several times one to the active
        # peak, so the steps measured to the basis most of them have (the session's own rule)
        to_impact = np.isfinite(col["impact_peak_bw"])
        majority = n_transient > n - n_transient
        lr_basis, lr_n = ("impact" if majority else "active"), int(np.sum(to_impact == majority))
        lr_name = "loading_rate_majority_bwps"
        col[lr_name] = np.where(to_impact == majority, col["loading_rate_avg_bwps"], np.nan)
        lines += [f"{n} steps over {dur / 60:.1f} min, model `{model_name}`" + mass_text, ""]
        if implausible:
            lines += [implausible, ""]
        if result.converted_from_g:
            lines += [f"**Units**: {G_CONVERTED}.", ""]
        lines += [
            "The contact time, active peak and impulse are validated against force plates (docs/accuracy.md); the"
            " impact peak and the loading rate are not: read them as relative figures within a session.",
            "",
        ]
        if report.n_rhythm_untrusted:
            lines += [
                (
                    f"**Irregular rhythm**: {report.n_rhythm_untrusted} step(s) came while the step times varied by"
                    " more than 25 % or many candidate contacts were rejected (walking, stumbling, a loose sensor):"
                    " read them with care (`rhythm_trusted` in the detector's status and /diagnostics)."
                ),
                "",
            ]
        feet = report.feet_count
        lines += [
            f"Feet: {feet['L']} left, {feet['R']} right, {feet['']} unlabelled"
            + (
                " (no angular velocity, or `sensor_site` auto where the pelvis and upper-back rules disagree)."
                if feet[""] > 2
                else "."
            ),
            "",
        ]
        lines += [
            "Every figure is the mean over the steps, except the cadence (median step frequency).",
            "",
            "| per step | whole session | first third | last third |",
            "|---|---|---|---|",
            (
                "| cadence (steps/min, median) |"
                f" {_num(60 * float(np.median(step_f)), '.0f') if len(step_f) else 'n/a'} | | |"
            ),
            (
                f"| contact time (ms, mean) | {m('contact_time_s', scale=1e3, spec='.0f')} |"
                f" {m('contact_time_s', first, 1e3, '.0f')} | {m('contact_time_s', last, 1e3, '.0f')} |"
            ),
            (
                f"| impact peak (BW, mean over the {n_transient} of {n} steps with an impact transient) |"
                f" {m('impact_peak_bw')} | {m('impact_peak_bw', first)} | {m('impact_peak_bw', last)} |"
            ),
            (
                f"| active peak (BW, mean) | {m('active_peak_bw')} | {m('active_peak_bw', first)} |"
                f" {m('active_peak_bw', last)} |"
            ),
            (
                f"| stance impulse (BW s, mean) | {m('impulse_bws', spec='.3f')} |"
                f" {m('impulse_bws', first, spec='.3f')} | {m('impulse_bws', last, spec='.3f')} |"
            ),
            (
                f"| average loading rate (BW/s, mean over the {lr_n} steps measured to the {lr_basis} peak; not"
                f" validated) | {m(lr_name, spec='.0f')} | {m(lr_name, first, spec='.0f')} |"
                f" {m(lr_name, last, spec='.0f')} |"
            ),
        ]
        if mass:
            lines.append(
                f"| active peak (N, mean) | {m('active_peak_n', spec='.0f')} | {m('active_peak_n', first, spec='.0f')}"
                f" | {m('active_peak_n', last, spec='.0f')} |"
            )
        lines += [
            "",
            f"Cumulative vertical impulse: {float(np.sum(col['impulse_bws'])):.1f} BW s over {n} steps (the sum).",
            "",
            "Plots: `grf_steps.png` (every step's force), `loads_over_time.png`, `contact_cadence.png`"
            + (", `overlay.png` and `bland_altman.png` (against the reference)." if metrics else "."),
        ]
    c = result.counters
    dropped = {
        k: v
        for k, v in c.items()
        if v
        and (
            k.startswith(("dropped", "rejected", "stances_r", "stances_a", "undecodable", "reference_out"))
            or k in ("gaps", "time_resets")
        )
    }
    n_all = report.n_steps
    fits = fit_flag_text(n_all, report.n_fit_failed, report.n_failed)
    lines += [
        "",
        "## Data quality",
        "",
        f"- IMU messages: {c.get('imu_messages', 0)} on `{result.imu_topic}`; {fits}.",
        "- Dropped or rejected: " + (", ".join(f"{k} {v}" for k, v in dropped.items()) if dropped else "nothing") + ".",
    ]
    if c.get("stances_unfinished_at_end"):
        lines.append(
            f"- {c['stances_unfinished_at_end']} stance(s) cut off by the end of the recording: not estimated, as a"
            " live node would not see them end."
        )
    if c.get("salvaged_truncated_bag"):
        lines.append(
            "- The bag was truncated (no MCAP footer: the recorder stopped abruptly); its complete chunks were"
            " salvaged."
        )
    if c.get("read_errors"):
        lines.append(
            "- The bag is damaged past some record: what came before it was processed, the rest could not be read."
        )
    if metrics and report.scorer is not None:
        sc = report.scorer
        lines += [
            "",
            "## Against the reference force",
            "",
            (
                f"- {metrics['n_detected_stances']} stances detected, {metrics['n_reference_stances']} in the reference"
                f" (F1 {_num(metrics['stance_f1'], '.3f')})."
            ),
            f"- Stance force RMSE: median {_num(metrics['grf_rmse_bw_median'], '.3f')} BW over the matched stances.",
            *_feet_lines(metrics),
            "",
            "Every feature on the matched stances (means; error = estimate - reference):",
            "",
            "| feature | estimate (mean) | reference (mean) | mean error | mean absolute error |",
            "|---|---|---|---|---|",
        ]
        for key, (name, unit) in FEATURE_NAMES.items():
            e, r = np.asarray(sc.est_features.get(key, ()), float), np.asarray(sc.ref_features.get(key, ()), float)
            scale, unit_shown, spec = (
                (1e3, "ms", ".0f")
                if unit == "s"
                else (1.0, unit, ".0f" if unit == "BW/s" else ".3f" if unit == "BW s" else ".2f")
            )
            if not len(e) and key == "impact_peak_bw":
                # no stance where both curves have a transient: nothing to compare, and the table says why
                lines.append(
                    f"| {name} ({unit_shown}) | a transient in {metrics['n_transient_estimate']} stances | "
                    f"a transient in {metrics['n_transient_reference']} stances | not comparable | not comparable |"
                )
                continue
            if not len(e):
                lines.append(f"| {name} ({unit_shown}) | n/a | n/a | n/a | n/a |")
                continue
            err = (e - r) * scale
            rel = np.abs(e - r) / np.abs(r) * 100 if np.all(r != 0) else np.full(len(r), np.nan)
            lines.append(
                f"| {name} ({unit_shown}) | {_num(float(np.mean(e)) * scale, spec)} |"
                f" {_num(float(np.mean(r)) * scale, spec)} | {_num(float(np.mean(err)), '+' + spec)} |"
                f" {_num(float(np.mean(np.abs(err))), spec)} ({_num(float(np.mean(rel)), '.1f', ' %')}) |"
            )
        lines += [
            "",
            (
                f"Impact transient: the reference has one in {metrics['n_transient_reference']} of the matched stances,"
                f" the estimate in {metrics['n_transient_estimate']} (precision"
                f" {_num(metrics['transient_precision'], '.2f')}, recall {_num(metrics['transient_recall'], '.2f')},"
                f" agreement {_num(metrics['transient_agreement'], '.2f')}); the impact peak is compared where both"
                f" have one ({metrics['impact_peak_n_pairs']} stances: 95 % limits"
                f" {_num(metrics['impact_peak_loa_low_bw'], '+.2f')} /"
                f" {_num(metrics['impact_peak_loa_high_bw'], '+.2f')} BW). Average loading rate: MAPE"
                f" {_num(metrics['loading_rate_avg_mape'], '.1f', ' %')}, bias"
                f" {_num(metrics['loading_rate_avg_bias_bwps'], '+.1f')} BW/s over"
                f" {metrics['loading_rate_avg_n_pairs']} stances, {metrics['loading_rate_avg_basis_differs']} of them"
                " measured to different peaks (one curve with a transient, the other without)."
            ),
            "",
            "Cadence has no reference figure (the force gives contacts, not which foot).",
        ]
    path.write_text("\n".join(lines) + "\n")


#: the balance features' names in the reports, with their units and display scale
_BALANCE_NAMES = {
    "contact_time_s": ("contact time", "ms", 1e3, ".0f"),
    "active_peak_bw": ("active peak", "BW", 1.0, ".2f"),
    "impulse_bws": ("stance impulse", "BW s", 1.0, ".3f"),
    "loading_rate_avg_bwps": ("average loading rate", "BW/s", 1.0, ".0f"),
}
_TREND_NAMES = {
    "contact_time_s": "contact time",
    "vertical_stiffness_kn_per_m": "vertical stiffness",
    "active_peak_bw": "active peak",
}


def _feet_lines(metrics: dict[str, Any]) -> list[str]:
    """The foot labels against each foot's force, where the reference has it."""
    if "foot_label_accuracy" not in metrics:
        return []
    if metrics.get("foot_reference_note"):
        return [f"- Foot labels: {metrics['foot_reference_note']}."]
    return [
        f"- Foot labels: {_num(100 * metrics['foot_label_accuracy'], '.0f', ' %')} right of the"
        f" {metrics['foot_labelled_steps']} labelled steps."
    ]


def _pm(value: float, spec: str, unit: str = "") -> str:
    """A half-interval: '±x unit', or 'n/a'."""
    text = _num(value, spec, unit)
    return text if text == "n/a" else f"±{text}"


def _duration(seconds: float) -> str:
    """Seconds below two minutes, minutes above (what a coach reads)."""
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def _session_md(session: SessionSummary, plots: bool) -> list[str]:
    """The session page of summary.md (running_load.features.session's figures, for a coach)."""
    f = session.figures()
    lines = ["", "## Session: bouts, balance, cumulative load, trends", ""]
    if not session.steps:
        lines += [
            f"No running step ({session.not_running} estimated step(s) were walking or implausible): 0 steps, 0 load.",
            "",
        ]
        return lines
    lines += [
        f"{session.steps} running steps in {int(f['bouts'])} bout(s) of running, {_duration(f['running_time_s'])}"
        f" running (a bout ends after {session.settings.running_timeout_s:g} s without a running step); cadence"
        f" {_num(f['cadence_spm'], '.0f')} steps/min; speed {_num(f['speed_mps'], '.2f', ' m/s')}"
        + (
            f", distance {_num(f['distance_m'], '.0f', ' m')}"
            if math.isfinite(f["distance_m"])
            else " (no speed given)"
        )
        + (
            f"; {session.not_running} step(s) left out (walking: duty factor above 0.5, or implausible)."
            if session.not_running
            else "."
        ),
        "",
        "| per step (mean) | value |",
        "|---|---|",
        f"| duty factor (contact / stride) | {_num(f['mean.duty_factor'], '.3f')} |",
        f"| vertical oscillation (mm) | {_num(f['mean.vertical_oscillation_m'] * 1e3, '.0f')} |",
        f"| vertical stiffness (kN/m) | {_num(f['mean.vertical_stiffness_kn_per_m'], '.1f')} |",
        f"| leg stiffness (kN/m) | {_num(f['mean.leg_stiffness_kn_per_m'], '.1f')} |",
        f"| confidence (0-1) | {_num(f['mean.confidence'], '.2f')} |",
        "",
        "Left/right balance, `(L - R) / mean` in %, with its 95 % interval (positive: the left is higher or longer):",
        "",
        "| feature | left | right | balance | 95 % interval | steps L / R |",
        "|---|---|---|---|---|---|",
    ]
    for key in BALANCE_FEATURES:
        name, unit, scale, spec = _BALANCE_NAMES[key]
        b = f"balance.{key}"
        lines.append(
            f"| {name} ({unit}) | {_num(f[b + '_left'] * scale, spec)} | {_num(f[b + '_right'] * scale, spec)} | "
            f"{_num(f[b + '_pct'], '+.1f', ' %')} | {_pm(f[b + '_ci95_pct'], '.1f', ' pp')} | "
            f"{int(f[b + '_n_left'])} / {int(f[b + '_n_right'])} |"
        )
    peak = "impact" if f["loading_rate_over_impact"] else "active"
    lines += [
        "",
        (
            f"The loading rate's balance is over the steps measured to the {peak} peak, the session's majority "
            "(a rate to the impact peak and one to the active peak differ 2-3 times on the same step)."
        ),
        "",
        (
            f"Cumulative load: {f['cumulative_impulse_bws']:.1f} BW s (sum of stance impulses); bone-loading index"
            f" {f['bone_loading_index']:.0f} BW^{BONE_LOADING_EXPONENT:g} (sum of peak^{BONE_LOADING_EXPONENT:g}: a"
            " step at twice the peak counts 16 times, Carter et al. 1987, Whalen et al. 1988)."
        ),
        "",
        "| bout | start (min) | duration (min) | steps | impulse (BW s) | bone-loading index |",
        "|---|---|---|---|---|---|",
    ]
    t0 = session.bouts[0].start_s
    for k, bout in enumerate(session.bouts[:50], 1):
        lines.append(
            f"| {k} | {(bout.start_s - t0) / 60:.1f} | {(bout.end_s - bout.start_s) / 60:.1f} | {bout.steps} | "
            f"{bout.impulse_bws:.1f} | {bout.bone_loading_index:.0f} |"
        )
    if len(session.bouts) > 50:
        lines.append(f"| ... | {len(session.bouts) - 50} more bouts in session.json | | | | |")
    lines += [
        "",
        (
            "Trends over the session (least-squares slope per 10 minutes, 95 % interval; a drift outside its interval"
            " is real, inside it is noise; n/a for a session of less than a minute, or a balance without labelled"
            " feet):"
        ),
        "",
        "| feature | change per 10 min | 95 % interval |",
        "|---|---|---|",
    ]
    for key, name in _TREND_NAMES.items():
        lines.append(
            f"| {name} | {_num(f[f'trend.{key}_pct_per_10min'], '+.2f', ' %')} |"
            f" {_pm(f[f'trend.{key}_ci95_pct_per_10min'], '.2f', ' %')} |"
        )
    for key in ("contact_time_s", "active_peak_bw"):
        name = _BALANCE_NAMES[key][0]
        lines.append(
            f"| {name} balance | {_num(f[f'trend.balance.{key}_pp_per_10min'], '+.2f', ' pp')} | "
            f"{_pm(f[f'trend.balance.{key}_ci95_pp_per_10min'], '.2f', ' pp')} |"
        )
    if plots:
        lines += [
            "",
            (
                "Plots: `session_balance.png` (left/right pairs), `session_load.png` (cumulative load and bouts), "
                "`session_trends.png` (contact time and active peak with their trend lines)."
            ),
        ]
    return lines


def _session_plots(
    plt, rep: Path, session: SessionSummary, series: dict[str, np.ndarray], col: dict[str, np.ndarray]
) -> None:
    """session_balance.png, session_load.png, session_trends.png."""
    f = session.figures()
    fig, axes = plt.subplots(1, len(BALANCE_FEATURES), figsize=(3.2 * len(BALANCE_FEATURES), 3.6), squeeze=False)
    for ax, key in zip(axes[0], BALANCE_FEATURES):
        name, unit, scale, _spec = _BALANCE_NAMES[key]
        b = f"balance.{key}"
        values = [f[b + "_left"] * scale, f[b + "_right"] * scale]
        if not all(math.isfinite(v) for v in values):
            # no labelled steps of one foot or both: say so instead of empty axes
            ax.text(0.5, 0.5, "no labelled steps of\nboth feet (the feet need\na gyro and sensor_site)", ha="center",
                    va="center", transform=ax.transAxes)
            ax.set(title=name, xticks=[], yticks=[])
            continue
        ax.bar(["left", "right"], values, color=["C0", "C1"])
        ax.set(
            title=f"{name}\n{_num(f[b + '_pct'], '+.1f', ' %')} {_pm(f[b + '_ci95_pct'], '.1f', ' pp')}",
            ylabel=f"{name} ({unit}, mean)",
        )
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle("left/right balance, (L - R) / mean with its 95 % interval")
    fig.tight_layout()
    fig.savefig(rep / "session_balance.png", dpi=110)
    plt.close(fig)
    t0 = session.bouts[0].start_s
    t_min = (series["touchdown_s"] - t0) / 60
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax[0].plot(t_min, series["impulse_bws"], "C0")
    ax[0].set(ylabel="cumulative impulse (BW s)")
    ax[1].plot(t_min, series["bone_loading_index"], "C3")
    ax[1].set(ylabel=f"bone-loading index (BW^{BONE_LOADING_EXPONENT:g})", xlabel="session time (min)")
    for a in ax:
        for bout in session.bouts:
            a.axvspan((bout.start_s - t0) / 60, (bout.end_s - t0) / 60, color="C2", alpha=0.12, lw=0)
        a.grid(alpha=0.3)
    ax[0].set(title=f"cumulative load over {len(session.bouts)} bout(s) of running (shaded)")
    fig.tight_layout()
    fig.savefig(rep / "session_load.png", dpi=110)
    plt.close(fig)
    if not len(col["touchdown_s"]):
        return
    t = (col["touchdown_s"] - t0) / 60
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for a, key, scale, label in (
        (ax[0], "contact_time_s", 1e3, "contact time (ms)"),
        (ax[1], "active_peak_bw", 1.0, "active peak (BW)"),
    ):
        y = col[key] * scale
        ok = np.isfinite(y)
        a.plot(t[ok], y[ok], ".", ms=3, alpha=0.5, label="one step")
        if ok.sum() >= 3 and math.isfinite(f[f"trend.{key}_pct_per_10min"]):  # no trend figure: no trend line
            slope, icpt = np.polyfit(t[ok], y[ok], 1)
            a.plot(
                t[ok],
                icpt + slope * t[ok],
                "k",
                label=f"trend {_num(f[f'trend.{key}_pct_per_10min'], '+.2f', ' %')} per 10 min",
            )
            a.legend(fontsize=8)
        a.set(ylabel=label)
        a.grid(alpha=0.3)
    ax[1].set(xlabel="session time (min)")
    fig.tight_layout()
    fig.savefig(rep / "session_trends.png", dpi=110)
    plt.close(fig)
