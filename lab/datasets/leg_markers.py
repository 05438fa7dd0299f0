"""Joint centres of the stance leg from marker clusters, and the stances of the segmented-leg fits.

The Hamner & Delp (2013) files have no static trial and no knee or ankle markers for most runners,
only clusters (three thigh, three shank markers), the foot's heel, toe and fifth metatarsal, and
the pelvis' ASIS/PSIS. Each joint centre is found functionally, by SCoRE (Ehrig et al. 2006): the
point fixed in both adjacent segments' frames, ``R1 c1 + o1 = R2 c2 + o2`` for every frame, solved
for ``c1, c2`` by linear least squares over the trial. A knee that only flexes leaves the point's
position along the flexion axis undetermined; the sagittal projection used by the models does not
depend on it.

Frames: the OpenSim lab (X forward, Y up, Z right, see :mod:`running_load.io.trc`); the models
work in the sagittal plane of a frame moving with the treadmill belt (``x = X + v t``), where the
foot stands still during the contact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from running_load.errors import DataFormatError
from running_load.io.trc import MarkerData
from running_load.signal.filters import FloatArray

#: the three markers of each segment's frame (side prefix ``R``/``L`` added); the pelvis' frame
#: uses both ASIS and the PSIS of the side
CLUSTERS: dict[str, tuple[str, str, str]] = {
    "pelvis": ("ASI", "OASI", "PSI"),
    "thigh": ("TH1", "TH2", "TH3"),
    "shank": ("TB1", "TB2", "TB3"),
    "foot": ("CAL", "TOE", "MT5"),
}
JOINT_SEGMENTS: dict[str, tuple[str, str]] = {
    "hip": ("pelvis", "thigh"),
    "knee": ("thigh", "shank"),
    "ankle": ("shank", "foot"),
}


def _names(segment: str, side: str) -> tuple[str, str, str]:
    other = "L" if side == "R" else "R"
    names = tuple(other + n[1:] if n.startswith("O") else side + n for n in CLUSTERS[segment])
    return names  # type: ignore[return-value]


def _frames(markers: MarkerData, segment: str, side: str) -> tuple[FloatArray, FloatArray]:
    """Origins (N, 3) and rotations (N, 3, 3) of a segment's marker frame."""
    names = _names(segment, side)
    missing = [n for n in names if n not in markers.markers]
    if missing:
        raise DataFormatError(f"segment {segment} needs markers {', '.join(missing)}, not in the file")
    a, b, c = (markers.markers[n] for n in names)
    e1 = b - a
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e3 = np.cross(b - a, c - a)
    e3 /= np.linalg.norm(e3, axis=1, keepdims=True)
    return a, np.stack([e1, np.cross(e3, e1), e3], axis=2)


def joint_centre(markers: MarkerData, joint: str, side: str) -> FloatArray:
    """The joint centre (N, 3, lab frame, m) by SCoRE over the whole trial (NaN where a marker is missing).

    Raises:
        DataFormatError: a marker is missing from the file, or too few complete frames.
    """
    (o1, r1), (o2, r2) = (_frames(markers, s, side) for s in JOINT_SEGMENTS[joint])
    ok = np.all(np.isfinite(o1), axis=1) & np.all(np.isfinite(o2), axis=1)
    ok &= np.all(np.isfinite(r1), axis=(1, 2)) & np.all(np.isfinite(r2), axis=(1, 2))
    if ok.sum() < 20:
        raise DataFormatError(f"{joint} ({side}): {int(ok.sum())} frames with every marker, need 20")
    a = np.concatenate([r1[ok], -r2[ok]], axis=2).reshape(-1, 6)
    rhs = (o2[ok] - o1[ok]).reshape(-1)
    c = np.linalg.lstsq(a, rhs, rcond=None)[0]
    p1 = o1 + np.einsum("nij,j->ni", r1, c[:3])
    p2 = o2 + np.einsum("nij,j->ni", r2, c[3:])
    return 0.5 * (p1 + p2)


@dataclass
class LegPoints:
    """Sagittal joint centres of one side, belt frame (x forward, y up), m.

    Attributes:
        t_s: frame times.
        hip / knee / ankle: (N, 2).
    """

    t_s: FloatArray
    hip: FloatArray
    knee: FloatArray
    ankle: FloatArray


def leg_points(markers: MarkerData, side: str, belt_speed_mps: float) -> LegPoints:
    """The stance leg's joint centres in the sagittal plane of the belt frame (``x = X + v t``)."""
    t = markers.t_s

    def sagittal(p: FloatArray) -> FloatArray:
        return np.c_[p[:, 0] + belt_speed_mps * t, p[:, 1]]

    return LegPoints(t, *(sagittal(joint_centre(markers, j, side)) for j in ("hip", "knee", "ankle")))


__all__ = ["CLUSTERS", "JOINT_SEGMENTS", "LegPoints", "joint_centre", "leg_points"]
