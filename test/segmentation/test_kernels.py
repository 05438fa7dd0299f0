"""The detector's kernels, compiled and as plain Python (where numba is missing): the same stances.

The compiled path is fed in chunks (as offline) and sample by sample (as the live node): the
stances, counters and status are identical whatever the chunking. A process without the compiled
kernels (``RUNNING_LOAD_COMPILED=0``) runs the same code as Python: its stances are the compiled
ones, events within 1e-9 s (well inside one sample), the same flags, feet, cues and counters.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from plain_path import detect, in_plain_process
from running_load import compiled
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.signal.synthetic import rotation_matrix, running_stream, standing_stream, walking_stream

pytestmark = pytest.mark.skipif(not compiled.ENABLED, reason="RUNNING_LOAD_COMPILED=0: nothing compiled to compare")


def _close(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-9 * max(1.0, abs(a))
    if isinstance(a, bytes) and isinstance(b, bytes):
        x, y = np.frombuffer(a), np.frombuffer(b)
        return x.shape == y.shape and bool(np.allclose(x, y, rtol=1e-9, atol=1e-9, equal_nan=True))
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_close(u, v) for u, v in zip(a, b))
    return a == b


def _assert_chunkings_equal(cases: list[tuple], chunks: tuple[int | None, ...]) -> list:
    """Every case in every chunking gives the first chunking's result; returns the results of the first."""
    first = detect([(*c[:5], chunks[0]) for c in cases])
    for chunk in chunks[1:]:
        assert detect([(*c[:5], chunk) for c in cases]) == first, chunk
    return first


def _assert_plain_equal(cases: list[tuple], compiled_results: list) -> int:
    """The plain process's results equal the compiled ones (events to 1e-9 s); returns the stance count."""
    plain = in_plain_process("detect", [(*c[:5], 1000) for c in cases])
    n = 0
    for (s_c, counters_c, status_c), (s_p, counters_p, status_p) in zip(compiled_results, plain, strict=True):
        assert len(s_c) == len(s_p)
        assert all(_close(a, b) for a, b in zip(s_c, s_p))
        assert counters_c == counters_p
        n += len(s_c)
    return n


def _trial_cases(shared_trials) -> list[tuple]:
    cases = []
    for trial in shared_trials:
        acc = np.c_[trial.ap_mps2, np.zeros_like(trial.ap_mps2), trial.vertical_mps2]
        cases.append((trial.t_s, acc, {}, None, None, None))
    for trial in shared_trials[::5]:
        acc = np.c_[trial.ap_mps2, np.zeros_like(trial.ap_mps2), trial.vertical_mps2]
        cases.append(
            (trial.t_s, acc, dict(vertical_axis="z", ap_axis="x", event_method="ap_extrema"), None, None, None)
        )
    return cases


def _raw_512_hz(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    with open(folder / "Sample_test_data.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["System_Timestamp_Plot_Zeroed"]) for r in rows]) / 1e3
    acc = np.array([[float(r["Accel_LN_X"]), float(r["Accel_LN_Y"]), float(r["Accel_LN_Z"])] for r in rows])
    return t, acc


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


def _synthetic_cases() -> list[tuple]:
    cases: list[tuple] = []
    for seed in (1, 2):
        t, acc = _faulty(seed)
        cases.append((t, acc, {}, None, None, None))
    s = running_stream(duration_s=5.0, peak_bw=2.6, seed=4)
    t = np.concatenate([s.t_s, s.t_s, s.t_s[:1500] + 0.002])  # looped twice, then a partial third
    acc = np.concatenate([s.accel_mps2] * 2 + [s.accel_mps2[:1500]])
    cases.append((t, np.clip(acc, -2.0 * G, 2.0 * G), dict(accel_range_g=2.0), None, None, None))
    cases.append((t, acc / G, {}, None, None, None))  # in g, converted
    cases.append((t, acc / G, dict(accel_units="mps2"), None, None, None))  # in g, refused
    r = running_stream(duration_s=6.0, seed=5)
    half = math.radians(-25.0) / 2
    q = np.tile([math.sin(half), 0.0, 0.0, math.cos(half)], (len(r.t_s), 1))  # a sensor-to-world quaternion
    q[100:110] = np.nan
    cases.append((r.t_s, r.accel_mps2 @ rotation_matrix("x", 25.0).T, dict(use_orientation=True), q, None, None))
    cases.append((r.t_s, r.accel_mps2, dict(vertical_axis="z", ap_axis="x"), None, None, None))
    for other in (walking_stream(duration_s=8.0), standing_stream(duration_s=5.0)):
        cases.append((other.t_s, other.accel_mps2, {}, None, None, None))
    g = running_stream(duration_s=16.0, seed=6)
    t, acc = g.t_s.copy(), g.accel_mps2.copy()
    for k in range(3000, 3400, 10):  # blocks reversed: 40 samples waiting at once in a 0.1 s window
        t[k : k + 10] = t[k : k + 10][::-1]
    cases.append((t, acc, dict(warmup_s=3.0, buffer_s=12.0, reorder_window_s=0.1), None, None, None))
    phase = math.pi * (g.t_s - g.t_s[0]) / 0.36
    gyro = np.c_[0.4 * np.sin(phase), 0.3 * np.cos(2 * phase), 0.8 * np.sin(phase + 0.3)]
    for kwargs in (
        dict(sensor_site="pelvis"),
        dict(toeoff_cue="ap_minimum"),
        dict(event_method="vertical_levels"),
        dict(vertical_axis="z", ap_axis="-x", sensor_site="upper_back"),
    ):
        cases.append((g.t_s, g.accel_mps2, kwargs, None, gyro, None))
    return cases


def test_shared_recordings_in_any_chunking_and_without_numba(
    shared_trials, shared_alcantara2022: Path, hamner: Path
) -> None:
    from running_load.io.trc import read_trc, virtual_imu

    cases = _trial_cases(shared_trials)
    t, acc = _raw_512_hz(shared_alcantara2022)
    cases += [(t, acc, {}, None, None, None), (t, acc @ rotation_matrix("y", 30.0).T, {}, None, None, None)]
    for subject, run in (("subject01", "Run_3"), ("subject03", "Run_4")):
        markers = read_trc(hamner / subject / f"{run}.trc")
        for site, sensor_site in (("sacrum", "pelvis"), ("c7", "upper_back")):
            imu = virtual_imu(markers, site)
            cases.append((imu.t_s, imu.accel_mps2, dict(sensor_site=sensor_site), None, imu.gyro_radps, None))
    results = _assert_chunkings_equal(cases, (1000, 7, None))
    assert _assert_plain_equal(cases, results) > 400
    feet = sum(s[10] is not None for r in results for s in r[0])
    assert feet > 40  # the foot labels were compared, not only empty fields


def test_fault_streams_in_any_chunking_and_without_numba() -> None:
    cases = _synthetic_cases()
    results = _assert_chunkings_equal(cases, (1000, 3, None))
    assert _assert_plain_equal(cases, results) > 100
    faulty = results[0][1]
    assert faulty["dropped_non_finite"] >= 5 and faulty["dropped_duplicate"] >= 6 and faulty["gaps"] == 1
    assert results[2][1]["time_resets"] == 2 and results[2][1]["saturated_samples"] > 100
    assert results[4][1]["dropped_units_refused"] > 0


def test_hostile_streams_in_any_chunking() -> None:
    """The property tests' hostile streams (NaN/Inf bursts, duplicates, permutations, gaps, g, mountings, jumps)."""
    from hypothesis import HealthCheck, given, settings
    from test_properties import EXAMPLES, hostile_streams

    @settings(
        max_examples=max(EXAMPLES // 20, 20),
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(hostile_streams())
    def check(stream) -> None:
        t, acc, chunk, _ = stream
        _assert_chunkings_equal([(t, acc, {}, None, None, None)], (chunk, None))

    check()
