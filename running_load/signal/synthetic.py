"""Synthetic trunk-IMU running streams with known contacts (tests, benchmarks, soak; no ROS).

The vertical specific force follows the force of a runner (trunk taken as the centre of mass): an
impact bump and an active hump in stance, zero in flight. The anterior-posterior specific force
has its local maximum at touch-down, the braking dip after it, propulsion, and a local minimum at
toe-off, as sacral accelerometers show. Everything is in the world frame, then rotated into the
sensor frame by ``rotation``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.signal.filters import FloatArray


@dataclass(frozen=True)
class SyntheticStream:
    """A generated stream.

    Attributes:
        t_s: stamps (s).
        accel_mps2: sensor-frame specific force (m/s^2), (N, 3).
        touchdowns_s: true touch-down stamps.
        toeoffs_s: true toe-off stamps.
        grf_per_kg: the vertical force per kg that generated the trunk signal (N/kg).
    """

    t_s: FloatArray
    accel_mps2: FloatArray
    touchdowns_s: FloatArray
    toeoffs_s: FloatArray
    grf_per_kg: FloatArray


def _bump(t: FloatArray, centre: float, width: float) -> FloatArray:
    return np.exp(-0.5 * ((t - centre) / width) ** 2)


def rotation_matrix(axis: str, degrees: float) -> FloatArray:
    """Rotation about a sensor axis (``x``, ``y`` or ``z``)."""
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def running_stream(
    duration_s: float = 10.0,
    rate_hz: float = 500.0,
    contact_s: float = 0.24,
    step_s: float = 0.36,
    peak_bw: float = 2.4,
    noise_g: float = 0.03,
    rotation: FloatArray | None = None,
    start_s: float = 0.0,
    seed: int = 0,
    jitter_s: float = 0.005,
) -> SyntheticStream:
    """Generate steady running.

    Args:
        duration_s: stream length (s).
        rate_hz: sample rate (Hz).
        contact_s: contact time (s).
        step_s: touch-down to touch-down (s).
        peak_bw: active peak (BW).
        noise_g: white noise on each axis (g).
        rotation: sensor-from-world rotation (3x3); None for an upright sensor (z up, x forward).
        start_s: stamp of the first sample.
        seed: random seed (noise and step-to-step variation).
        jitter_s: standard deviation of the step-to-step variation of step time (s).
    """
    rng = np.random.default_rng(seed)
    t = start_s + np.arange(int(round(duration_s * rate_hz))) / rate_hz
    vert = np.zeros_like(t)
    ap = np.full_like(t, -0.05 * G)
    tds, tos = [], []
    td = start_s + 0.13
    while td + contact_s < t[-1]:
        to = td + contact_s
        tds.append(td)
        tos.append(to)
        i0, i1 = np.searchsorted(t, td), np.searchsorted(t, to, side="right")  # samples within [td, to]
        tc = t[i0:i1] - td
        tau = np.clip(tc / contact_s, 0.0, 1.0)
        hump = peak_bw * np.sin(np.pi * tau) ** 1.5
        impact = 0.9 * peak_bw * np.sin(np.pi * np.clip(tc / 0.05, 0, 1)) * (tc < 0.05)
        vert[i0:i1] = G * np.maximum(hump, impact)
        td += step_s + rng.normal(0, jitter_s)
    # AP bumps over +-0.4 s around each contact only (beyond, exp(-0.5 (0.4/0.03)^2) < 1e-38): linear
    # in the stream length, so that hours of running are cheap to generate
    for td, to in zip(tds, tos):
        j0, j1 = np.searchsorted(t, td - 0.4), np.searchsorted(t, to + 0.4)
        w = t[j0:j1]
        ap[j0:j1] += G * (
            0.35 * _bump(w, td, 0.012)
            - 1.0 * _bump(w, td + 0.04, 0.014)
            + 0.45 * _bump(w, td + 0.6 * (to - td), 0.03)
            - 0.5 * _bump(w, to, 0.012)
        )
    ml = 0.15 * G * np.sin(np.pi * (t - start_s) / step_s)
    world = np.stack([ap, ml, vert], axis=1)
    world += rng.normal(0, noise_g * G, world.shape)
    r = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    sensor = world @ r.T
    return SyntheticStream(t, sensor, np.array(tds), np.array(tos), vert.copy())


def walking_stream(duration_s: float = 10.0, rate_hz: float = 500.0, seed: int = 0) -> SyntheticStream:
    """Walking: no flight, trunk specific force within about 0.6-1.4 g (no running step in it)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration_s * rate_hz))) / rate_hz
    vert = G * (1.0 + 0.35 * np.sin(2 * np.pi * 1.9 * t) + 0.1 * np.sin(2 * np.pi * 3.8 * t + 0.5))
    ap = G * 0.25 * np.sin(2 * np.pi * 1.9 * t + 1.0)
    ml = G * 0.1 * np.sin(np.pi * 1.9 * t)
    acc = np.stack([ap, ml, vert], axis=1) + rng.normal(0, 0.02 * G, (len(t), 3))
    return SyntheticStream(t, acc, np.array([]), np.array([]), vert)


def standing_stream(
    duration_s: float = 10.0, rate_hz: float = 500.0, seed: int = 0, tilt_deg: float = 0.0
) -> SyntheticStream:
    """Standing still or a sensor on a table: gravity plus noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration_s * rate_hz))) / rate_hz
    world = np.zeros((len(t), 3))
    world[:, 2] = G
    acc = world @ rotation_matrix("y", tilt_deg).T + rng.normal(0, 0.01 * G, (len(t), 3))
    return SyntheticStream(t, acc, np.array([]), np.array([]), np.full(len(t), G))
