"""The offline report's plots (matplotlib, Agg): per step, against a reference, and the session's."""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from running_load.evaluation.metrics import bland_altman
from running_load.evaluation.streaming import ReferenceScorer
from running_load.features.session import BALANCE_FEATURES, BONE_LOADING_EXPONENT, SessionSummary
from running_load.offline.report_text import BALANCE_NAMES, FEATURE_NAMES, interval_columns, num, plus_minus
from running_load.pipeline.fit_pool import can_fork_helpers, child_of


def pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


#: draw part of the plots in a forked child (False: all here, for a test that inspects the figures)
PLOTS_ASIDE = True


class PlotsAside:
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


def two_panels(plt, path: Path, t: np.ndarray, top: list, top_label: str, bottom: list, bottom_label: str) -> None:
    """Two stacked per-step panels over session time (``t`` in minutes).

    Each series is ``(label, values)`` or ``(label, values, lo, hi)``, the last drawn with each step's
    95 % interval as a bar. Every series has a colour of its own across both panels, so that a legend
    names one series only.
    """
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    k = 0
    for a, series, label in ((ax[0], top, top_label), (ax[1], bottom, bottom_label)):
        for name, values, *bounds in series:
            if bounds:
                lo, hi = bounds
                bars = np.vstack([np.fmax(values - lo, 0.0), np.fmax(hi - values, 0.0)])
                a.errorbar(
                    t,
                    values,
                    yerr=np.nan_to_num(bars),
                    fmt=".",
                    label=f"{name} (bars: 95 % interval)",
                    color=f"C{k}",
                    ecolor=f"C{k}",
                    elinewidth=0.6,
                    alpha=0.8,
                )
            else:
                a.plot(t, values, ".", label=name, color=f"C{k}")
            k += 1
        a.set(ylabel=label)
        a.grid(alpha=0.3)
        if len(series) > 1 or any(len(x) > 2 for x in series):
            a.legend()
    ax[1].set(xlabel="session time (min)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


OVERLAY_PANELS = 12


def reference_plots(scorer: ReferenceScorer, rep: Path, plt) -> None:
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


def session_plots(
    plt, rep: Path, session: SessionSummary, series: dict[str, np.ndarray], col: dict[str, np.ndarray]
) -> None:
    """session_balance.png, session_load.png, session_trends.png."""
    f = session.figures()
    fig, axes = plt.subplots(1, len(BALANCE_FEATURES), figsize=(3.2 * len(BALANCE_FEATURES), 3.6), squeeze=False)
    for ax, key in zip(axes[0], BALANCE_FEATURES):
        name, unit, scale, _spec = BALANCE_NAMES[key]
        b = f"balance.{key}"
        values = [f[b + "_left"] * scale, f[b + "_right"] * scale]
        if not all(math.isfinite(v) for v in values):
            # no labelled steps of one foot or both: say so instead of empty axes
            ax.text(
                0.5,
                0.5,
                "no labelled steps of\nboth feet (the feet need\na gyro and sensor_site)",
                ha="center",
                va="center",
                transform=ax.transAxes,
            )
            ax.set(title=name, xticks=[], yticks=[])
            continue
        ax.bar(["left", "right"], values, color=["C0", "C1"])
        ax.set(
            title=f"{name}\n{num(f[b + '_pct'], '+.1f', ' %')} {plus_minus(f[b + '_ci95_pct'], '.1f', ' pp')}",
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
                label=f"trend {num(f[f'trend.{key}_pct_per_10min'], '+.2f', ' %')} per 10 min",
            )
            a.legend(fontsize=8)
        a.set(ylabel=label)
        a.grid(alpha=0.3)
    ax[1].set(xlabel="session time (min)")
    fig.tight_layout()
    fig.savefig(rep / "session_trends.png", dpi=110)
    plt.close(fig)


def step_plots(rep: Path, col: dict[str, np.ndarray], curves: list[tuple[np.ndarray, np.ndarray, int]]) -> None:
    """grf_steps.png (``curves``: ms from touch-down, BW, step index), loads_over_time.png, contact_cadence.png."""
    plt = pyplot()
    n_ok = len(col["touchdown_s"])
    fig, ax = plt.subplots(figsize=(8.5, 4.5))
    cmap = plt.get_cmap("viridis")
    norm = plt.Normalize(vmin=1, vmax=max(n_ok, 2))
    # the curves as one collection: it builds and draws far faster than one line artist per
    # curve, with the same lines and colours
    if curves:
        from matplotlib.collections import LineCollection

        segments = [np.column_stack([t_ms, bw]) for t_ms, bw, _ in curves]
        colors = [cmap(norm(k + 1)) for _, _, k in curves]
        ax.add_collection(LineCollection(segments, colors=colors, linewidths=0.8, alpha=0.6))
        ax.autoscale_view()
    kept = len(curves)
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
        two_panels(
            plt,
            rep / "loads_over_time.png",
            t,
            [
                ("impact peak", col["impact_peak_bw"]),
                ("active peak", col["active_peak_bw"], *interval_columns(col, "active_peak_bw")),
            ],
            "peak (BW)",
            [("impulse", col["impulse_bws"], *interval_columns(col, "impulse_bws"))],
            "stance impulse (BW s)",
        )
        two_panels(
            plt,
            rep / "contact_cadence.png",
            t,
            [("contact time", *(v * 1e3 for v in (col["contact_time_s"], *interval_columns(col, "contact_time_s"))))],
            "contact time (ms)",
            [("cadence", 60.0 * col["step_frequency_hz"])],
            "cadence (steps/min)",
        )
