"""Stance events where the field differs from the lab: the input's bandwidth, slow running, dropouts.

Writes the ``field`` section of ``lab/results/validation.md``. Every figure is held out by runner
(each runner's events detected with the population offsets of the other runners,
:func:`lab.validation.generalisation.held_out_settings`):

* bandwidth: the six Hamner runners' virtual IMUs built with a marker low-pass of 8, 10, 12, 15, 20
  and 30 Hz, the Alcantara trials low-passed again (zero-phase, 4th order) at 10 and 15 Hz: the
  touch-down and toe-off bias per site and speed at every cut-off, how far it moves across them,
  and the trials with F1 >= 0.98;
* dropouts: gaps of 0.1, 0.5 and 2 s cut into every recording (one every 3 s, from 1.5 s on): of
  the reference contacts that no gap touches (a contact, with 30 ms either side), the share found
  as without gaps.

Usage::

    python -m lab.validation.field --hamner ../shared/data/hamner2013_running \
        --alcantara ../shared/data/alcantara2022_sacral_accel_grf --out lab/results/validation.md
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy.signal

from lab.validation.generalisation import (
    EventRow,
    Recording,
    alcantara_recordings,
    detect,
    hamner_recordings,
    held_out_settings,
    runner_lags,
)
from lab.validation.report import replace_section
from running_load.constants import MATCH_TOLERANCE_S, MERGED_REFERENCE_CONTACT_S
from running_load.evaluation.matching import match_contacts
from running_load.segmentation import DetectorSettings

#: the marker low-passes of the bandwidth table (Hz): the issue's
HAMNER_CUTOFFS_HZ = (8.0, 10.0, 12.0, 15.0, 20.0, 30.0)
#: the real sensor's extra low-passes (Hz; None: as shipped, 20 Hz by its authors)
ALCANTARA_CUTOFFS_HZ = (None, 15.0, 10.0)
#: the dropouts' lengths (s), one every GAP_EVERY_S from GAP_FIRST_S
GAP_LENGTHS_S = (0.1, 0.5, 2.0)
GAP_EVERY_S = 3.0
GAP_FIRST_S = 1.5
#: a contact this near a gap (either side) is one the gap cuts
GAP_MARGIN_S = 0.03


def lowpassed(rec: Recording, cutoff_hz: float) -> Recording:
    """The recording with its IMU signals low-passed again (zero-phase Butterworth, 4th order overall)."""
    rate = 1.0 / float(np.median(np.diff(rec.t_s)))
    sos = scipy.signal.butter(2, cutoff_hz, fs=rate, output="sos")
    acc = scipy.signal.sosfiltfilt(sos, rec.accel_mps2, axis=0)
    gyro = None if rec.gyro_radps is None else scipy.signal.sosfiltfilt(sos, rec.gyro_radps, axis=0)
    return dataclasses.replace(rec, accel_mps2=acc, gyro_radps=gyro, label=f"{rec.label} +{cutoff_hz:g} Hz")


def with_gaps(rec: Recording, length_s: float) -> tuple[Recording, list[tuple[float, float]]]:
    """The recording with dropouts of ``length_s`` cut out, and the gaps (start, end)."""
    t = rec.t_s
    gaps, start = [], float(t[0]) + GAP_FIRST_S
    while start + length_s < float(t[-1]) - 0.5:
        gaps.append((start, start + length_s))
        start += max(GAP_EVERY_S, length_s + 1.5)
    keep = np.ones(len(t), dtype=bool)
    for a, b in gaps:
        keep &= ~((t >= a) & (t < b))
    out = dataclasses.replace(
        rec,
        t_s=t[keep],
        accel_mps2=rec.accel_mps2[keep],
        gyro_radps=None if rec.gyro_radps is None else rec.gyro_radps[keep],
        label=f"{rec.label} gaps {length_s:g} s",
    )
    return out, gaps


def _cut(contact: Any, gaps: Sequence[tuple[float, float]]) -> bool:
    lo, hi = contact.touchdown_s - GAP_MARGIN_S, contact.toeoff_s + GAP_MARGIN_S
    return any(a < hi and b > lo for a, b in gaps)


def _found(rec: Recording, settings: DetectorSettings) -> set[int]:
    """The reference contacts (indices) that the detector finds in ``rec``."""
    found = detect(rec, settings)
    refs = [c for c, *_ in rec.contacts]
    match = match_contacts(
        [d.stance.touchdown_s for d in found], refs, MATCH_TOLERANCE_S, MERGED_REFERENCE_CONTACT_S
    )
    return {j for _, j in match.pairs}


def dropouts(recs: Sequence[Recording], lags: dict[str, Any], base: DetectorSettings) -> dict[str, Any]:
    """Per gap length: the uncut contacts found without gaps, and those of them lost with the gaps."""
    out: dict[str, Any] = {}
    for length in GAP_LENGTHS_S:
        kept = lost = cut = 0
        for rec in recs:
            settings = held_out_settings(lags, rec.runner, base)
            whole = _found(rec, settings)
            gapped, gaps = with_gaps(rec, length)
            if not gaps:
                continue
            found = _found(gapped, settings)
            for j in whole:
                if _cut(rec.contacts[j][0], gaps):
                    cut += 1
                elif j in found:
                    kept += 1
                else:
                    lost += 1
        out[f"{length:g}"] = {"uncut_found_without_gaps": kept + lost, "lost": lost, "cut": cut}
    return out


def bandwidth(
    hamner: Path | None, alcantara: Path | None, base: DetectorSettings, log: Any = print
) -> dict[str, Any]:
    """Per cut-off: the events' bias per site and speed, and the trials' F1 (held out by runner)."""
    sets: list[tuple[str, list[Recording]]] = []
    for cutoff in HAMNER_CUTOFFS_HZ if hamner is not None else ():
        sets.append((f"hamner {cutoff:g}", hamner_recordings(hamner, cutoff_hz=cutoff)))
    for cutoff in ALCANTARA_CUTOFFS_HZ if alcantara is not None else ():
        recs = alcantara_recordings(alcantara)
        sets.append((f"alcantara {cutoff or 20:g}", recs if cutoff is None else [lowpassed(r, cutoff) for r in recs]))
    out: dict[str, Any] = {}
    for name, recs in sets:
        lags = runner_lags(recs, base)
        groups: dict[str, EventRow] = {}
        f1 = []
        for rec in recs:
            row = EventRow(rec.label)
            found = detect(rec, held_out_settings(lags, rec.runner, base))
            row.add(rec, found)
            f1.append(row.f1)
            groups.setdefault(f"{rec.site} {rec.speed_mps:g}", EventRow(rec.site)).add(rec, found)
        out[name] = {
            "trials": len(recs),
            "trials_f1_098": int(sum(v >= 0.98 for v in f1)),
            "f1_min": float(min(f1)) if f1 else math.nan,
            "groups": {
                k: {
                    "td_bias_ms": float(np.mean(g.td_err) * 1e3) if g.td_err else math.nan,
                    "to_bias_ms": float(np.mean(g.to_err) * 1e3) if g.to_err else math.nan,
                    "ct_mape": float(np.mean(g.ct_ape)) if g.ct_ape else math.nan,
                    "f1": g.f1,
                }
                for k, g in sorted(groups.items())
            },
        }
        log(f"{name}: F1 >= 0.98 in {out[name]['trials_f1_098']} of {len(recs)}, min {out[name]['f1_min']:.2f}")
    return out


def _spread(res: dict[str, Any], prefix: str, key: str) -> dict[str, float]:
    """Per group: the largest minus the smallest bias across the cut-offs of ``prefix`` (ms)."""
    by_group: dict[str, list[float]] = collections.defaultdict(list)
    for name, r in res.items():
        if name.startswith(prefix):
            for g, v in r["groups"].items():
                if math.isfinite(v[key]):
                    by_group[g].append(v[key])
    return {g: max(v) - min(v) for g, v in by_group.items() if len(v) > 1}


def render(bw: dict[str, Any], drops: dict[str, Any]) -> str:
    """The section of validation.md."""
    lines = [
        "Held out by runner. **Bandwidth**: the input low-passed before the detector; F1 per trial, the events'",
        "bias (estimate minus force, ms) per site and speed, and how far it moves across the cut-offs.",
        "",
        "| input | trials F1 >= 0.98 | lowest F1 |",
        "|---|---|---|",
    ]
    for name, r in bw.items():
        lines.append(f"| {name} Hz | {r['trials_f1_098']} of {r['trials']} | {r['f1_min']:.2f} |")
    for prefix in ("hamner", "alcantara"):
        td, to = _spread(bw, prefix, "td_bias_ms"), _spread(bw, prefix, "to_bias_ms")
        if not td:
            continue
        lines += ["", f"{prefix}: the bias's range across the cut-offs (ms)", "", "| group | touch-down | toe-off |"]
        lines.append("|---|---|---|")
        for g in sorted(td):
            lines.append(f"| {g} | {td[g]:.1f} | {to.get(g, math.nan):.1f} |")
    lines += [
        "",
        "**Dropouts**: gaps cut into every recording; of the contacts no gap touches (30 ms margin) that are",
        "found without gaps, those lost with them.",
        "",
        "| gap | uncut contacts | lost | contacts the gaps cut |",
        "|---|---|---|---|",
    ]
    for length, r in drops.items():
        lines.append(f"| {length} s | {r['uncut_found_without_gaps']} | {r['lost']} | {r['cut']} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hamner", type=Path, required=True)
    parser.add_argument("--alcantara", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=None, help="markdown file whose field section is replaced")
    parser.add_argument("--only", choices=("bandwidth", "dropouts"), default=None)
    args = parser.parse_args(argv)
    log = lambda m: print(m, file=sys.stderr)  # noqa: E731
    base = DetectorSettings()
    bw: dict[str, Any] = {}
    drops: dict[str, Any] = {}
    if args.only in (None, "dropouts"):
        recs = hamner_recordings(args.hamner) + alcantara_recordings(args.alcantara)
        drops = dropouts(recs, runner_lags(recs, base), base)
        log(f"dropouts: {drops}")
    if args.only in (None, "bandwidth"):
        bw = bandwidth(args.hamner, args.alcantara, base, log)
    text = render(bw, drops)
    if args.out:
        replace_section(args.out, "field", text, {"bandwidth": bw, "dropouts": drops})
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
