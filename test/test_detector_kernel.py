"""The detector's compiled per-sample kernel against its scalar reference path: the same stances, the same counters.

The kernel (``segmentation/kernels.py``) runs the scalar path's operations in the same order on
the same doubles, so the comparison is exact: every stance's stamps, window samples, vertical
signal, flags, step time, foot and extras, and every counter and status field. The compiled
path is fed in chunks (as offline and the benchmarks feed it) and sample by sample (as the live
node does); the reference path one sample at a time through the scalar ``push``.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from running_load import compiled
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.segmentation import detector as detector_module
from running_load.signal.synthetic import rotation_matrix, running_stream, standing_stream, walking_stream

pytestmark = pytest.mark.skipif(not compiled.ENABLED, reason="RUNNING_LOAD_COMPILED=0: no kernel to compare")


def _key(out) -> list[tuple]:
    rows = []
    for d in out:
        st = d.stance
        extra = tuple((k, "nan" if isinstance(v, float) and math.isnan(v) else v) for k, v in sorted(st.extra.items()))
        rows.append((
            st.touchdown_s, st.toeoff_s, d.declared_at_s, st.t_s.tobytes(), st.f_vertical_mps2.tobytes(), int(st.flags),
            st.step_time_s, st.impulse_period_s, d.index, "nan" if math.isnan(d.tilt_deg) else d.tilt_deg, d.foot.foot, d.foot.confidence,
            extra,
        ))  # fmt: skip
    return rows


def _status(det: StanceDetector) -> str:
    return repr(det.status)  # NaN fields compare equal as text


def _feed(det, t, acc, q=None, gyro=None, chunk=None, flush=True):
    if chunk is None:  # sample by sample, as the live node
        out = []
        for k in range(len(t)):
            out += det.push(t[k], acc[k], None if q is None else tuple(q[k]), None if gyro is None else tuple(gyro[k]))
    else:
        out = []
        for k in range(0, len(t), chunk):
            sl = slice(k, k + chunk)
            out += det.push_many(t[sl], acc[sl], None if q is None else q[sl], None if gyro is None else gyro[sl])
    return out + (det.flush() if flush else [])


def _assert_same(t, acc, settings=None, q=None, gyro=None, chunks=(1000, None)) -> int:
    """The compiled path in each chunking equals the scalar path; returns the stance count."""
    ref = StanceDetector(settings or DetectorSettings(), compiled_path=False)
    want = _key(_feed(ref, t, acc, q, gyro))
    for chunk in chunks:
        det = StanceDetector(settings or DetectorSettings(), compiled_path=True)
        got = _key(_feed(det, t, acc, q, gyro, chunk))
        assert got == want, f"chunk {chunk}: {len(got)} stances against {len(want)}"
        assert det.counters == ref.counters, chunk
        assert _status(det) == _status(ref), chunk
    return len(want)


def test_the_default_follows_the_switch(monkeypatch) -> None:
    assert StanceDetector().compiled_path
    monkeypatch.setattr(detector_module, "compiled", type("Off", (), {"ENABLED": False}))
    assert not StanceDetector().compiled_path


def test_shared_recordings_identical(shared_trials) -> None:
    n = 0
    for trial in shared_trials:
        acc = np.c_[trial.ap_mps2, np.zeros_like(trial.ap_mps2), trial.vertical_mps2]
        n += _assert_same(trial.t_s, acc, chunks=(1000,))
    for trial in shared_trials[::5]:
        acc = np.c_[trial.ap_mps2, np.zeros_like(trial.ap_mps2), trial.vertical_mps2]
        n += _assert_same(trial.t_s, acc, DetectorSettings(vertical_axis="z", ap_axis="x", event_method="ap_extrema"),
                          chunks=(None, 7))
    assert n > 300


def test_raw_512_hz_recording_identical(shared_alcantara2022: Path) -> None:
    with open(shared_alcantara2022 / "Sample_test_data.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["System_Timestamp_Plot_Zeroed"]) for r in rows]) / 1e3
    acc = np.array([[float(r["Accel_LN_X"]), float(r["Accel_LN_Y"]), float(r["Accel_LN_Z"])] for r in rows])
    n = _assert_same(t, acc, chunks=(1000, None, 1))
    n += _assert_same(t, acc @ rotation_matrix("y", 30.0).T, chunks=(250,))
    assert n > 20


def test_hamner_virtual_imu_bag_reprocessed_identically(hamner: Path, tmp_path: Path, monkeypatch) -> None:
    """A marker-derived sacral IMU with its gyro, as a bag, through reprocess_bag on both detector paths."""
    import json

    from running_load.cli import import_trc, reprocess_bag

    bag = tmp_path / "run"
    assert import_trc.main([str(hamner / "subject03" / "Run_4.trc"), str(hamner / "subject03" / "Run_4_grf.mot"),
                            "-o", str(bag), "--site", "sacrum", "--body-mass-kg", "70"]) == 0
    assert reprocess_bag.main([str(bag), "-o", str(tmp_path / "fast"), "--body-mass-kg", "70", "--no-plots", "--reference-topic", "force_plate"]) == 0
    monkeypatch.setattr(detector_module, "compiled", type("Off", (), {"ENABLED": False}))  # the detector's path only
    assert reprocess_bag.main([str(bag), "-o", str(tmp_path / "plain"), "--body-mass-kg", "70", "--no-plots", "--reference-topic", "force_plate"]) == 0

    def steps(out: Path) -> list[list[str]]:
        rows = list(csv.reader((out / "steps.csv").open()))
        drop = [k for k, name in enumerate(rows[0]) if "wall" in name or name == "fit_time_s"]
        return [[v for k, v in enumerate(r) if k not in drop] for r in rows]

    fast, plain = steps(tmp_path / "fast"), steps(tmp_path / "plain")
    assert fast == plain and len(fast) > 10
    metrics = [json.loads((tmp_path / name / "metrics.json").read_text()) for name in ("fast", "plain")]
    for m in metrics:
        for k in [k for k in m if "wall" in k or k.endswith("_s_per_s") or "speed" in k]:
            del m[k]
    assert metrics[0] == metrics[1]


def test_hamner_virtual_imu_with_gyro_identical(hamner: Path) -> None:
    from running_load.io.trc import read_trc, virtual_imu

    markers = read_trc(hamner / "subject01" / "Run_3.trc")
    n = 0
    for site in ("sacrum", "c7"):
        imu = virtual_imu(markers, site)
        settings = DetectorSettings(sensor_site="pelvis" if site == "sacrum" else "upper_back")
        n += _assert_same(imu.t_s, imu.accel_mps2, settings, gyro=imu.gyro_radps, chunks=(64, None))
    assert n > 20


def _faulty(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A running stream with every fault the detector counts: NaN, duplicates, reordering, a gap, a late sample."""
    s = running_stream(duration_s=8.0, seed=seed)
    t, acc = s.t_s.copy(), s.accel_mps2.copy()
    rng = np.random.default_rng(seed)
    acc[rng.choice(len(t), 5, replace=False), rng.integers(0, 3)] = np.nan
    acc[1500, 0] = np.inf
    t[2000] = np.nan
    idx = np.sort(rng.choice(len(t), 8, replace=False))
    t, acc = np.insert(t, idx, t[idx]), np.insert(acc, idx, acc[idx], axis=0)  # duplicates
    t[1000], t[1001] = t[1001], t[1000]  # within the reorder window
    t[3000], t[3002] = t[3002], t[3000]
    t, acc = np.insert(t, 2500, t[2400]), np.insert(acc, 2500, acc[2400], axis=0)  # 200 ms late
    keep = np.ones(len(t), bool)
    keep[3200:3260] = False  # a 120 ms gap
    return t[keep], acc[keep]


@pytest.mark.parametrize("seed", [1, 2])
def test_fault_streams_identical(seed: int) -> None:
    t, acc = _faulty(seed)
    n = _assert_same(t, acc, chunks=(1000, 3, None))
    ref = StanceDetector(compiled_path=False)
    _feed(ref, t, acc)
    c = ref.counters
    assert n > 10 and c.dropped_non_finite >= 5 and c.dropped_duplicate >= 6 and c.dropped_out_of_order == 1 and c.gaps == 1


def test_time_reset_saturation_and_units_identical() -> None:
    s = running_stream(duration_s=5.0, peak_bw=2.6, seed=4)
    t = np.concatenate([s.t_s, s.t_s, s.t_s[:1500] + 0.002])  # looped twice, then a partial third
    acc = np.concatenate([s.accel_mps2] * 2 + [s.accel_mps2[:1500]])
    clipped = np.clip(acc, -2.0 * G, 2.0 * G)
    _assert_same(t, clipped, DetectorSettings(accel_range_g=2.0), chunks=(1000, 1))
    _assert_same(t, acc / G, chunks=(499,))  # in g, converted
    _assert_same(t, acc / G, DetectorSettings(accel_units="mps2"), chunks=(499,))  # in g, refused
    ref = StanceDetector(DetectorSettings(accel_range_g=2.0), compiled_path=False)
    _feed(ref, t, clipped)
    assert ref.counters.time_resets == 2 and ref.counters.saturated_samples > 100


def test_orientation_axes_and_non_running_identical() -> None:
    s = running_stream(duration_s=6.0, seed=5)
    rot = rotation_matrix("x", 25.0)
    acc = s.accel_mps2 @ rot.T
    # a sensor-to-world quaternion of that mounting (x, y, z, w), a few samples without one (NaN)
    half = math.radians(-25.0) / 2
    q = np.tile([math.sin(half), 0.0, 0.0, math.cos(half)], (len(s.t_s), 1))
    q[100:110] = np.nan
    _assert_same(s.t_s, acc, DetectorSettings(use_orientation=True), q=q, chunks=(333, None))
    _assert_same(s.t_s, s.accel_mps2, DetectorSettings(vertical_axis="z", ap_axis="x"), chunks=(50,))
    for other in (walking_stream(duration_s=8.0), standing_stream(duration_s=5.0)):
        _assert_same(other.t_s, other.accel_mps2, chunks=(1000, None))


def test_growing_buffers_mixed_feeding_and_settings_changes_identical() -> None:
    """Longer windows than the preallocated arrays hold; push and push_many mixed; new settings mid-stream."""
    s = running_stream(duration_s=16.0, seed=6)
    t, acc = s.t_s.copy(), s.accel_mps2.copy()
    for k in range(3000, 3400, 10):  # blocks reversed: 40 samples waiting at once in a 0.1 s window
        t[k : k + 10] = t[k : k + 10][::-1]
    settings = DetectorSettings(warmup_s=3.0, buffer_s=12.0, reorder_window_s=0.1)
    _assert_same(t, acc, settings, chunks=(4000, None))
    changed = DetectorSettings(warmup_s=3.0, buffer_s=12.0, reorder_window_s=0.1, on_fraction=0.5)
    outs = []
    for path in (False, True):
        det = StanceDetector(settings, compiled_path=path)
        out = _feed(det, t[:4000], acc[:4000], chunk=None if not path else 700, flush=False)
        det.update_settings(changed)
        out += [x for k in range(4000, 4100) for x in det.push(t[k], acc[k])]
        out += _feed(det, t[4100:], acc[4100:], chunk=None if not path else 1000)
        outs.append((_key(out), det.counters, _status(det)))
    assert outs[0] == outs[1] and len(outs[0][0]) > 30


def test_hostile_streams_identical() -> None:
    """The property tests' hostile streams (NaN/Inf bursts, duplicates, permutations, gaps, g, mountings, jumps)."""
    from hypothesis import HealthCheck, given, settings
    from test_properties import EXAMPLES, hostile_streams

    @settings(max_examples=max(EXAMPLES // 20, 20), deadline=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(hostile_streams())
    def check(stream) -> None:
        t, acc, chunk, _ = stream
        _assert_same(t, acc, chunks=(chunk,))

    check()


# ---- the stance completions: compiled helpers against the plain ones, on the compiled per-sample path


def _completions_same(t, acc, settings=None, gyro=None, chunk=256) -> list:
    """Both completions on one per-sample path give the same stances, counters and status; returns the stances."""
    outs, dets = [], []
    for fast in (True, False):
        det = StanceDetector(settings or DetectorSettings(), compiled_path=True, compiled_completion=fast)
        outs.append(_feed(det, t, acc, gyro=gyro, chunk=chunk))
        dets.append(det)
    assert _key(outs[0]) == _key(outs[1]), f"{len(outs[0])} stances against {len(outs[1])}"
    assert dets[0].counters == dets[1].counters
    assert _status(dets[0]) == _status(dets[1])
    return outs[0]


def _coverage(out: list) -> dict[str, int]:
    """How many stances carry each thing the completion computes (a comparison of empty fields proves nothing)."""
    return {
        "step": sum(d.stance.step_time_s is not None for d in out),
        "impulse_period": sum(d.stance.impulse_period_s is not None for d in out),
        "oscillation": sum(math.isfinite(d.stance.extra["vertical_oscillation_m"]) for d in out),
        "foot": sum(d.foot.foot is not None for d in out),
        "irregular": sum(bool(d.stance.flags & detector_module.StanceFlag.IRREGULAR_RATE) for d in out),
        "rhythm": sum(d.stance.extra["rhythm_trusted"] == 1.0 for d in out),
    }


def test_compiled_completions_equal_plain_on_shared_recordings(shared_trials, hamner: Path) -> None:
    from running_load.io.trc import read_trc, virtual_imu

    out = []
    for trial in shared_trials[::2]:
        acc = np.c_[trial.ap_mps2, np.zeros_like(trial.ap_mps2), trial.vertical_mps2]
        out += _completions_same(trial.t_s, acc)
    for trial in shared_trials[1::6]:
        acc = np.c_[trial.ap_mps2, np.zeros_like(trial.ap_mps2), trial.vertical_mps2]
        for method in ("ap_extrema", "vertical_levels"):
            out += _completions_same(trial.t_s, acc, DetectorSettings(vertical_axis="z", ap_axis="x", event_method=method))
    # marker-derived IMUs with their gyro: the pelvis centre, the foot labels, the upper back
    for subject, run in (("subject01", "Run_3"), ("subject03", "Run_4")):
        markers = read_trc(hamner / subject / f"{run}.trc")
        for site, sensor_site in (("sacrum", "pelvis"), ("c7", "upper_back")):
            imu = virtual_imu(markers, site)
            out += _completions_same(imu.t_s, imu.accel_mps2, DetectorSettings(sensor_site=sensor_site), gyro=imu.gyro_radps)
    cov = _coverage(out)
    assert len(out) > 300 and cov["step"] > 250 and cov["impulse_period"] > 250 and cov["oscillation"] > 250, cov
    assert cov["foot"] > 40 and cov["rhythm"] > 200, cov


def _synthetic_gyro(t: np.ndarray, step_s: float = 0.36) -> np.ndarray:
    """A trunk's yaw and roll that swing once a stride (the foot labels' cue) and some pitch."""
    phase = math.pi * (t - t[0]) / step_s
    return np.c_[0.4 * np.sin(phase), 0.3 * np.cos(2 * phase), 0.8 * np.sin(phase + 0.3)]


def test_compiled_completions_equal_plain_on_synthetic_streams() -> None:
    out = []
    s = running_stream(duration_s=20.0, seed=11, rotation=rotation_matrix("x", 20.0))
    gyro = _synthetic_gyro(s.t_s)
    for settings in (
        DetectorSettings(),  # free-fall edges, the toe-off cue chosen per stream
        DetectorSettings(sensor_site="pelvis"),  # the pelvis centre from the gyro
        DetectorSettings(toeoff_cue="ap_minimum"),
        DetectorSettings(toeoff_cue="edge", to_edge_fraction=0.3),
        DetectorSettings(event_method="ap_extrema"),
        DetectorSettings(event_method="vertical_levels"),
        DetectorSettings(vertical_axis="z", ap_axis="-x", sensor_site="upper_back"),
    ):
        out += _completions_same(s.t_s, s.accel_mps2, settings, gyro=gyro)
    # non-uniform stamps (the edges' slope on a non-uniform grid), a rate irregular enough to flag, short and long steps
    rng = np.random.default_rng(12)
    r = running_stream(duration_s=20.0, seed=12, jitter_s=0.0)
    t = r.t_s + rng.uniform(-0.0009, 0.0009, len(r.t_s))
    t[6000:6400] = r.t_s[6000] + np.cumsum(rng.choice([0.001, 0.004], 400))  # uneven, still in order
    t[6400:] += t[6399] + 0.002 - r.t_s[6400]
    out += _completions_same(t, r.accel_mps2, gyro=_synthetic_gyro(t))
    for contact_s, step_s in ((0.18, 0.30), (0.30, 0.45)):
        q = running_stream(duration_s=12.0, seed=13, contact_s=contact_s, step_s=step_s)
        out += _completions_same(q.t_s, q.accel_mps2, gyro=_synthetic_gyro(q.t_s, step_s), chunk=1000)
    t_f, acc_f = _faulty(3)  # NaN, duplicates, reordering, a gap: aborted and rejected stances
    out += _completions_same(t_f, acc_f, chunk=7)
    cov = _coverage(out)
    assert len(out) > 400 and cov["irregular"] >= 1 and cov["foot"] > 100 and cov["oscillation"] > 300, cov


def test_completion_kernels_equal_plain_helpers() -> None:
    """Each compiled helper against its plain function on inputs the streams rarely reach (uniform grids, NaN, edges)."""
    from running_load.segmentation import kernels as kn
    from running_load.signal.filters import vertical_excursion_m

    rng = np.random.default_rng(21)
    for n in (1, 5, 8, 9, 127, 128, 129, 300, 1001, 5000):
        a = rng.normal(size=n) * 10.0 ** rng.uniform(-3, 3, n)
        assert 0.0 + kn.pairwise_sum(a, 0, n) == np.sum(a) and detector_module._np_mean(a.tolist()) == np.mean(a)
        assert detector_module._np_std(a.tolist()) == np.std(a)
    checked = 0
    for k in range(300):
        n = int(rng.integers(30, 400))
        uniform = k % 3 == 0
        t = np.arange(n) * 0.002 if uniform else np.cumsum(rng.uniform(0.001, 0.003, n))
        f = np.convolve(rng.normal(size=n), np.ones(25) / 5.0, mode="same") + 5.0 * np.sin(np.linspace(0, 6, n))
        if k % 17 == 0:
            f[rng.integers(0, n)] = np.nan
        lo, hi = sorted(rng.uniform(t[0] - 0.05, t[-1] + 0.05, 2))
        level = float(rng.uniform(-2, 4))
        want = detector_module._free_fall_edges(t, f, lo, hi, 0.05, 0.04, 0.3, 0.4)
        got = kn.free_fall_edges(t, f, lo, hi, 0.05, 0.04, 0.3, 0.4)
        assert np.array_equal(want, got, equal_nan=True), (k, want, got)
        for maximum in (True, False):
            for edge in (True, False):
                w, g = detector_module._extremum(t, f, lo, hi, maximum, edge), kn.extremum(t, f, lo, hi, maximum, edge)
                assert w == g or (math.isnan(w) and math.isnan(g)), (k, w, g)
        for rising in (True, False):
            w = detector_module._last_crossing_before(t, f, level, hi, lo, rising=rising, default=-1.0)
            assert w == kn.last_crossing_before(t, f, level, hi, lo, rising, -1.0), k
        w, g = detector_module._first_crossing_after(t, f, level, lo, hi), kn.first_crossing_after(t, f, level, lo, hi)
        assert w == g or (math.isnan(w) and math.isnan(g)), (k, w, g)
        w, g = detector_module._free_fall_level(t, f, lo, hi, 0.04, level), kn.free_fall_level(t, f, lo, hi, 0.04, level)
        assert w == g or (math.isnan(w) and math.isnan(g)), (k, w, g)
        checked += math.isfinite(w)
        start, stop = float(t[0] + rng.uniform(-0.004, 0.02)), float(t[0] + rng.uniform(0.0, 1.2 * (t[-1] - t[0])))
        w, g = vertical_excursion_m(t, f, start, stop), kn.vertical_excursion(t, f, start, stop, G)
        assert w == g or (math.isnan(w) and math.isnan(g)), (k, w, g)
        checked += math.isfinite(w) + math.isfinite(want[0]) + math.isfinite(want[1])
    assert checked > 300
