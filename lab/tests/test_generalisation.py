"""Every runner, speed and site: marker import, stance events, foot labels, event timing calibration."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from running_load.calibration import CalibrationError, timing_from_differences
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.evaluation.matching import match_contacts
from running_load.segmentation import DetectorSettings, StanceDetector

REPO = Path(__file__).resolve().parents[2]
SAMPLES = sorted((REPO / "data" / "sample").glob("*.csv"))


def test_the_athletes_timing_calibration_narrows_its_events(hamner: Path) -> None:
    """First halves of three runners' trials calibrate their timing; the second halves' events tighten.

    The validation's "events after the athlete's timing calibration" table, on a subset: the
    offsets between runners are what the population default cannot know.
    """
    from lab.validation import generalisation as gen

    recs = gen.hamner_recordings(hamner, subjects=["subject01", "subject03", "subject04"], speeds=[3.0, 4.0])
    lags = gen.runner_lags(recs, DetectorSettings())
    held = {r.label: gen.held_out_settings(lags, r.runner, DetectorSettings()) for r in recs}
    found = {r.label: gen.detect(r, held[r.label]) for r in recs}
    cal = gen.timing_calibrated_events(recs, held, found)
    assert sorted(cal["after"]) == ["c7 3", "c7 4", "sacrum 3", "sacrum 4"]
    with pytest.raises(CalibrationError, match="at least 10"):
        timing_from_differences(DetectorSettings(), [0.01] * 9, [0.0] * 9)

    def width_ms(err: list[float]) -> float:
        return float(2 * 1.96 * np.std(np.asarray(err) * 1e3, ddof=1))

    for label, after in cal["after"].items():
        before = cal["before"][label]
        assert len(after.ct_ape) >= 20 and len(before.ct_ape) >= 20, label  # the second halves: 21-23 timed pairs
        # touch-down limits' width, measured 24-30 ms before, 6-19 ms after (ratios 0.19-0.68)
        assert width_ms(after.td_err) < 0.75 * width_ms(before.td_err), label
    pooled = {k: [x for t in cal[k].values() for x in t.ct_ape] for k in ("before", "after")}
    to_err = {k: [x for t in cal[k].values() for x in t.to_err] for k in ("before", "after")}
    # pooled contact-time MAPE measured 5.04 -> 2.46 %; toe-off limits' width 44 -> 28 ms
    assert np.mean(pooled["after"]) < 0.7 * np.mean(pooled["before"])
    assert width_ms(to_err["after"]) < 0.8 * width_ms(to_err["before"])


def test_timing_calibration_follows_a_runner_whose_toeoff_lag_falls_with_the_rhythm(hamner: Path) -> None:
    """subject10's toe-off lag falls with the step time where the population's rises: the athlete's line follows it.

    The first halves of the four speeds at C7 calibrate (population defaults as the start), the
    second halves are scored. Measured: the speeds' mean toe-off errors +31.1 / +21.2 / +11.8 /
    +3.0 ms (2-5 m/s) before, +12.8 / +3.7 / -4.2 / -3.4 ms after; contact-time MAPE 6.7 -> 4.3 %.
    """
    from lab.validation import generalisation as gen

    recs = [r for r in gen.hamner_recordings(hamner, subjects=["subject10"]) if r.site == "c7"]
    assert len(recs) == 4
    held = {r.label: DetectorSettings() for r in recs}
    found = {r.label: gen.detect(r, held[r.label]) for r in recs}
    cal = gen.timing_calibrated_events(recs, held, found)
    assert sorted(cal["after"]) == ["c7 2", "c7 3", "c7 4", "c7 5"]

    def spread_ms(which: str) -> float:
        means = [np.mean(t.to_err) * 1e3 for t in cal[which].values()]
        return float(max(means) - min(means))

    assert spread_ms("after") < 0.7 * spread_ms("before")  # measured 17.0 against 28.1 ms
    mape = {k: np.mean([x for t in cal[k].values() for x in t.ct_ape]) for k in ("before", "after")}
    assert mape["after"] < 0.75 * mape["before"], mape


def test_a_foot_on_both_belts_is_one_contact_without_a_foot() -> None:
    from lab.validation.generalisation import _per_foot_contacts

    t = np.arange(0.0, 2.0, 0.001)

    def hump(t0: float, t1: float) -> np.ndarray:
        return np.where((t > t0) & (t < t1), 1500.0 * np.sin(np.pi * (t - t0) / (t1 - t0)), 0.0)

    left = hump(0.2, 0.45) + hump(1.25, 1.5) * 0.6  # the third contact straddles the split: 60 % left
    right = hump(0.75, 1.0) + hump(1.26, 1.49) * 0.4
    out = _per_foot_contacts(t, left, right, 75.0)
    assert [foot for _, foot, *_ in out] == ["L", "R", None]
    c, _, t_c, f_c = out[2]
    assert abs(c.touchdown_s - 1.25) < 0.01 and abs(c.toeoff_s - 1.5) < 0.01
    assert abs(f_c.max() - 1500.0 / 75.0) < 0.5  # both belts' force, per kg


def test_hamner_recordings_leave_out_what_they_cannot_read(hamner: Path, tmp_path: Path, capsys) -> None:
    """One odd trial does not stop a validation: a site without its markers is left out with a note."""
    from lab.validation.generalisation import hamner_recordings

    (tmp_path / "subject01").mkdir()
    lines = (hamner / "subjects.csv").read_text().splitlines()
    (tmp_path / "subjects.csv").write_text(
        "\n".join([lines[0]] + [ln for ln in lines[1:] if ln.startswith("subject01")]) + "\n"
    )
    for name in ("Run_4.trc", "Run_4_grf.mot", "Run_3_grf.mot"):
        (tmp_path / "subject01" / name).symlink_to(hamner / "subject01" / name)
    trc = (hamner / "subject01" / "Run_3.trc").read_text().splitlines()
    trc[3] = trc[3].replace("\tC7\t", "\tC7x\t")  # the upper-back marker renamed: no c7 site in this trial
    (tmp_path / "subject01" / "Run_3.trc").write_text("\n".join(trc) + "\n")
    recs = hamner_recordings(tmp_path)
    assert [r.label for r in recs] == ["subject01 3 m/s sacrum", "subject01 4 m/s sacrum", "subject01 4 m/s c7"]
    err = capsys.readouterr().err
    assert "subject01 3 m/s c7 left out" in err and "C7" in err
    assert all(len(r.contacts) >= 10 and {c[1] for c in r.contacts} == {"L", "R"} for r in recs)


def test_the_free_fall_level_narrows_the_pelvis_toeoffs_held_out(hamner: Path) -> None:
    """At the pelvis' centre the free-fall level cue narrows the toe-off limits, held out by runner.

    C7 keeps the edge.
    """
    from lab.validation import generalisation as gen

    recs = gen.hamner_recordings(hamner)
    spread: dict[float, dict[str, float]] = {}
    for level_g in (0.0, DetectorSettings().level_toeoff_g):
        base = DetectorSettings(level_toeoff_g=level_g)
        lags = gen.runner_lags(recs, base)
        errors: dict[tuple[str, float], list[float]] = {}
        cues: dict[str, set[str]] = {"sacrum": set(), "c7": set()}
        for rec in recs:
            found = gen.detect(rec, gen.held_out_settings(lags, rec.runner, base))
            refs = [c for c, *_ in rec.contacts]
            for i, j in match_contacts([d.stance.touchdown_s for d in found], refs, 0.02).pairs:
                errors.setdefault((rec.site, rec.speed_mps), []).append(found[i].stance.toeoff_s - refs[j].toeoff_s)
                cues[rec.site].add(found[i].toeoff_cue)
        assert cues["c7"] == {"edge"}
        assert ("free_fall_level" in cues["sacrum"]) == (level_g > 0)
        # the wider of the 95 % limits of agreement (bias +- 1.96 SD), ms
        spread[level_g] = {
            f"{site} {speed:g}": 1e3 * (abs(np.mean(e)) + 1.96 * np.std(e)) for (site, speed), e in errors.items()
        }
    without, with_level = spread[0.0], spread[DetectorSettings().level_toeoff_g]
    # measured (ms): sacrum 3/4/5 m/s 30.0/25.6/37.6 -> 24.8/17.4/30.0 (2 m/s 50.6 -> 48.3); C7 unchanged
    for group in ("sacrum 3", "sacrum 4", "sacrum 5"):
        assert with_level[group] < without[group] - 3.0, (group, without[group], with_level[group])
    assert with_level["sacrum 4"] < 20.0
    for group in ("c7 2", "c7 3", "c7 4", "c7 5"):
        assert with_level[group] == pytest.approx(without[group], abs=0.5), group


def _paced(recs: list, speeds: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, list]:
    """One runner's trials at ``speeds`` joined into one stream, each cut in the middle of its first and last flight.

    Returns the stamps, specific force, angular velocity and the reference contacts as
    (contact, trial's place in ``speeds``, the contact's place in its trial).
    """
    by_speed = {r.speed_mps: r for r in recs}
    ts, accs, gyros, contacts = [], [], [], []
    t_next = 0.0
    for place, speed in enumerate(speeds):
        rec = by_speed[speed]
        c = [x[0] for x in rec.contacts]
        keep = (rec.t_s >= 0.5 * (c[0].toeoff_s + c[1].touchdown_s)) & (
            rec.t_s < 0.5 * (c[-2].toeoff_s + c[-1].touchdown_s)
        )
        shift = t_next - rec.t_s[keep][0]
        ts.append(rec.t_s[keep] + shift)
        accs.append(rec.accel_mps2[keep])
        gyros.append(None if rec.gyro_radps is None else rec.gyro_radps[keep])
        contacts += [
            (dataclasses.replace(x, touchdown_s=x.touchdown_s + shift, toeoff_s=x.toeoff_s + shift), place, k)
            for k, x in enumerate(c[1:-1])
        ]
        t_next = ts[-1][-1] + float(np.median(np.diff(rec.t_s)))
    gyro = None if gyros[0] is None else np.concatenate(gyros)
    return np.concatenate(ts), np.concatenate(accs), gyro, contacts


def test_the_toeoff_lags_take_a_change_of_pace_within_three_stances(hamner: Path) -> None:
    """The lags' rhythm holds the stance's own step: after a change of pace the toe-offs take it within three stances.

    Each runner's trials at 2, 5, 3 and 4 m/s are joined in flight into one stream (a change of
    pace between steps, both sites). With the rhythm the median of the 8 steps before the stance,
    the toe-off ran late after a speed-up and early after a slow-down for 4-5 stances (the
    stale, longer or shorter rhythm); with the stance's own step among the last 4 the 3rd-5th
    stances keep under a third of that difference. Measured (mean toe-off error, ms, the 3rd-5th stances after a
    change, speed-ups minus slow-downs; population lags): sacrum +33.9 -> +9.7, C7 +16.7 -> -2.4
    (own step and the 8 before it -> own step and the 3 before it).
    """
    from lab.validation import generalisation as gen

    recs = gen.hamner_recordings(hamner)
    signature: dict[tuple[str, int], float] = {}
    speeds = (2.0, 5.0, 3.0, 4.0)
    for steps in (9, DetectorSettings().rhythm_steps):
        after: dict[tuple[str, str], list[float]] = {}
        for site in ("sacrum", "c7"):
            for runner in sorted({r.runner for r in recs}):
                t, acc, gyro, contacts = _paced([r for r in recs if r.runner == runner and r.site == site], speeds)
                settings = DetectorSettings(rhythm_steps=steps, sensor_site=gen.SITE_OF[site])
                det = StanceDetector(settings)
                found = det.push_many(t, acc, gyro=gyro) + det.flush()
                refs = [c for c, _, _ in contacts]
                for i, j in match_contacts([d.stance.touchdown_s for d in found], refs, 0.02).pairs:
                    _, place, k = contacts[j]
                    if place > 0 and 2 <= k <= 4:
                        change = "up" if speeds[place] > speeds[place - 1] else "down"
                        after.setdefault((site, change), []).append(found[i].stance.toeoff_s - refs[j].toeoff_s)
        for site in ("sacrum", "c7"):
            signature[site, steps] = 1e3 * (np.mean(after[site, "up"]) - np.mean(after[site, "down"]))
    for site in ("sacrum", "c7"):
        assert abs(signature[site, 4]) < 0.4 * abs(signature[site, 9]), (site, signature)
        assert abs(signature[site, 4]) < 12.0, (site, signature)


def test_the_force_tail_runs_from_its_last_fall_through_the_level_to_the_toeoff() -> None:
    """A force falling linearly from 2.5 BW to zero over 100 ms.

    Its tail below 0.3 BW is 12 % of the fall, less what lies under 20 N.
    """
    from lab.validation import generalisation as gen

    t = np.arange(0.0, 0.2001, 0.001)
    f = np.where(t <= 0.1, 2.5 * G * t / 0.1, 2.5 * G * (0.2 - t) / 0.1)  # N/kg
    mass_kg = 70.0
    toeoff_s = 0.2 - 0.1 * (20.0 / mass_kg) / (2.5 * G)  # where it falls through 20 N
    assert gen.force_tail_s(t, f, toeoff_s) == pytest.approx((0.1 * 0.3 / 2.5) - (0.2 - toeoff_s), abs=1e-9)
    # a bump after the fall through the level starts the tail again from its own fall
    bumped = np.where((t > 0.19) & (t < 0.195), 0.5 * G, f)
    assert gen.force_tail_s(t, bumped, toeoff_s) < 0.006
    assert math.isnan(gen.force_tail_s(t, 0.2 * f / 2.5, toeoff_s))  # never above 0.3 BW: no tail


def test_at_2_mps_the_runners_force_tails_alone_fill_the_toeoff_limits(hamner: Path) -> None:
    """The force's tail below the trunk's cue differs between runners at 2 m/s by more than a +-25 ms limit can hold.

    The same detector on the force itself (a perfect centre-of-mass signal, lags held out by runner)
    is then outside +-25 ms at 2 m/s but well inside at 5 m/s, where the trunk signal's own motion
    is what widens the pelvis' limits.
    """
    from lab.validation import generalisation as gen

    recs = gen.hamner_recordings(hamner)
    tails = gen.force_tails(recs)
    # measured (ms): between-runner SD 12.6 / 5.6 / 6.2 / 4.3 at 2-5 m/s, within a trial 5.2 / 1.1 / 0.7 / 1.0
    assert tails["sacrum", "2"]["between_sd_s"] * 1.96 > 0.022
    for speed in ("3", "4", "5"):
        assert tails["sacrum", speed]["between_sd_s"] < 0.008, speed
        assert tails["sacrum", speed]["within_sd_s"] < 0.003, speed
    forced = gen.force_signal_events(recs, DetectorSettings())
    limits = {speed: gen._stats(forced["sacrum", speed].to_err)[1:] for speed in ("2", "5")}  # 95 % limits, ms
    # measured: -34 / +34 ms at 2 m/s, -11 / +7 at 5 m/s (the six runners; lab/results/validation.md, with the Alcantara
    # runner among the held-out lags: -37 / +32 and -12 / +7; the pelvis' trunk signal at 5 m/s: -27 / +22)
    assert max(-limits["2"][0], limits["2"][1]) > 28.0, limits
    assert max(-limits["5"][0], limits["5"][1]) < 15.0, limits
    assert all(f >= 0.98 for f in forced["sacrum", "5"].f1_trials)


def test_the_contact_time_spread_splits_each_runners_offset_from_the_rest() -> None:
    """Two runners 20 ms apart with 2 ms scatter.

    The split names both, and taking each one's mean off leaves the scatter.
    """
    from lab.validation import generalisation as gen

    rng = np.random.default_rng(5)
    trials = []
    for runner, offset_s in (("a", 0.010), ("b", -0.010)):
        for _ in range(2):
            err = offset_s + rng.normal(0.0, 0.002, 40)
            trials.append({"group": ("sacrum", "4"), "runner": runner, "ct_err_s": list(err), "ct_ref_s": [0.2] * 40})
    trials.append(
        {"group": ("c7", "4"), "runner": "a", "ct_err_s": [0.0, 0.001], "ct_ref_s": [0.2, 0.2]}
    )  # too few: no group
    spread = gen.contact_time_spread(trials)
    assert list(spread) == [("sacrum", "4")]
    sp = spread["sacrum", "4"]
    assert sp["runner_means_s"]["a"] == pytest.approx(0.010, abs=0.001) and sp["runner_means_s"]["b"] == pytest.approx(
        -0.010, abs=0.001
    )
    assert sp["between_sd_s"] == pytest.approx(0.0141, abs=0.001)  # two means 20 ms apart
    assert sp["within_sd_s"] == pytest.approx(0.002, abs=0.0005)
    assert sp["mape_pct"] == pytest.approx(5.0, abs=0.2)  # 10 ms of 200
    assert sp["offset_removed_mape_pct"] == pytest.approx(100 * 0.0016 / 0.2, abs=0.15)  # mean |N(0, 2 ms)| of 200 ms


def test_at_the_upper_back_the_contact_time_error_is_each_runners_own_offset(hamner: Path) -> None:
    """C7 at 4 m/s, lags held out by runner.

    The runners' mean contact-time errors spread far more than the stances within a trial.
    """
    from lab.validation import generalisation as gen

    recs = gen.hamner_recordings(hamner)
    lags = gen.runner_lags(recs, DetectorSettings())  # every speed: the lags' slope against the rhythm needs them
    trials = []
    for rec in [r for r in recs if r.speed_mps == 4.0]:
        row = gen.EventRow(rec.label)
        row.add(rec, gen.detect(rec, gen.held_out_settings(lags, rec.runner, DetectorSettings())))
        trials.append(
            {"group": (rec.site, "4"), "runner": rec.runner, "ct_ref_s": row.ct_ref_s, "ct_err_s": row.ct_err}
        )
    sp = gen.contact_time_spread(trials)
    c7, pelvis = sp["c7", "4"], sp["sacrum", "4"]
    # measured (ms): c7 runner SD 14.2, within a trial 3.9, MAPE 5.2 % -> 1.4 % less each runner's mean; the pelvis
    # 6.2 / 6.9 (lab/results/validation.md, with the Alcantara runner among the lags: c7 13.9 / 3.9, 5.1 -> 1.4 %)
    assert c7["between_sd_s"] > 2.5 * c7["within_sd_s"], c7
    assert c7["offset_removed_mape_pct"] < 0.5 * c7["mape_pct"], c7
    assert pelvis["between_sd_s"] < 0.6 * c7["between_sd_s"], (pelvis, c7)
