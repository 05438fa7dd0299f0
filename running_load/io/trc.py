"""OpenSim marker (``.trc``) and force (``.mot``) files, and a virtual trunk IMU built from markers.

A lab without a wearable validates with what it has: marker trajectories and a force plate (the
seed paper fitted the MSD model to marker-based trunk accelerations). :func:`virtual_imu` turns
the markers of one site into what an IMU fixed there would report:

- the segment frame from the site's markers (x forward, y left, z up of the segment): ``sacrum``
  from the ASIS/PSIS markers, ``c7`` (upper back) from C7, the clavicle and the acromions;
- the sensor's position: the mid-PSIS point (sacrum) or the C7 marker;
- positions low-passed (4th-order zero-lag Butterworth, ``cutoff_hz``, default 12 Hz: marker noise
  is amplified by f^2 by the double differentiation; 10-15 Hz keeps the running step's harmonics
  up to the fifth at 3 Hz step frequency), then differentiated twice by central differences;
- the specific force ``a - g`` rotated into the sensor frame (REP-145: +9.81 m/s^2 up at rest);
  the angular velocity from consecutive orientations (``log(R_k^T R_k+1) / dt``, sensor frame);
  the orientation (sensor to a z-up world: x forward, y left) as a quaternion.

Lab frame: OpenSim's is X forward (running direction), Y up, Z right, millimetres; a lab's own
export may be Z up, or the runner may face -X. :func:`lab_axes` reads the lab's up and forward axes
from the site's own markers (the segment's mean up and forward directions: a standing or running
trunk is upright within a few tens of degrees), so gravity and the world frame follow the file, and
an ambiguous file is an error, not a silently wrong specific force.
Short marker gaps (NaN or missing frames, at most ``max_gap_s``) are filled by cubic interpolation;
longer ones are reported and the samples there are left out of the output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.interpolate
import scipy.signal
from scipy.spatial.transform import Rotation

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import DataFormatError
from running_load.signal.filters import FloatArray

#: markers of each site: the sensor's position, and the markers its frame is built from
SITE_MARKERS: dict[str, tuple[str, ...]] = {
    "sacrum": ("RASI", "LASI", "RPSI", "LPSI"),
    "c7": ("C7", "CLAV", "RACR", "LACR"),
}
#: other labs' names for the site's markers (upper case, letters and digits only; a ``Subject:``
#: prefix of a Vicon export is dropped): Plug-in Gait, CAST (``RIAS``), OpenSim's examples
#: (``R.ASIS``), ISB-style names. Used when the file lacks the standard name and no alias is given.
MARKER_SYNONYMS: dict[str, frozenset[str]] = {
    "RASI": frozenset({"RASI", "RASIS", "RIAS", "ASISR", "RIGHTASIS"}),
    "LASI": frozenset({"LASI", "LASIS", "LIAS", "ASISL", "LEFTASIS"}),
    "RPSI": frozenset({"RPSI", "RPSIS", "RIPS", "PSISR", "RIGHTPSIS"}),
    "LPSI": frozenset({"LPSI", "LPSIS", "LIPS", "PSISL", "LEFTPSIS"}),
    "C7": frozenset({"C7", "CV7", "VC7", "C7SPINOUS", "SPINEC7"}),
    "CLAV": frozenset({"CLAV", "IJ", "SJN", "JN", "JUGULARNOTCH", "SUPRASTERNAL"}),
    "RACR": frozenset({"RACR", "RACROMION", "RAC", "RSHO", "RSHOULDER", "ACRR"}),
    "LACR": frozenset({"LACR", "LACROMION", "LAC", "LSHO", "LSHOULDER", "ACRL"}),
}
# OpenSim's lab axes in the z-up world of the output (x forward, y left, z up): world = LAB_TO_WORLD @ lab
LAB_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
#: the segment's mean up (forward) direction must lie this close to one lab axis (cosine) to name it
AXIS_MIN_COSINE = 0.7


@dataclass
class MarkerData:
    """Marker trajectories of a ``.trc`` file.

    Attributes:
        t_s: frame times (s).
        rate_hz: the file's data rate.
        markers: name -> (N, 3) positions in metres, lab frame (NaN where missing).
        units: the file's length unit.
    """

    t_s: FloatArray
    rate_hz: float
    markers: dict[str, FloatArray]
    units: str


@dataclass
class ForceData:
    """Ground reaction forces of a ``_grf.mot`` file (vertical, N).

    Attributes:
        t_s: sample times (s).
        right_n / left_n: vertical force under each foot (None when the file has one plate).
        total_n: their sum.
        right_cop_x_m / left_cop_x_m: each plate's centre of pressure along X (m, lab frame), when
            the file has ``*_ground_force_px`` columns.
    """

    t_s: FloatArray
    total_n: FloatArray
    right_n: FloatArray | None = None
    left_n: FloatArray | None = None
    right_cop_x_m: FloatArray | None = None
    left_cop_x_m: FloatArray | None = None


@dataclass
class VirtualImu:
    """What an IMU fixed to the site would report, at the marker rate.

    Attributes:
        t_s: sample times (s).
        accel_mps2: (N, 3) specific force in the sensor frame.
        gyro_radps: (N, 3) angular velocity in the sensor frame.
        orientation_xyzw: (N, 4) sensor-to-world quaternion (world: x forward, y left, z up).
        site: ``sacrum`` or ``c7``.
        gaps: ``(start_s, stop_s)`` of marker gaps too long to fill (their samples are left out).
    """

    t_s: FloatArray
    accel_mps2: FloatArray
    gyro_radps: FloatArray
    orientation_xyzw: FloatArray
    site: str
    gaps: list[tuple[float, float]] = field(default_factory=list)


def read_trc(path: str | Path) -> MarkerData:
    """Read an OpenSim ``.trc`` marker file (tab-separated; names on header line 4).

    Raises:
        DataFormatError: not a marker file, or a header that does not match its data.
    """
    p = Path(path)
    try:
        lines = p.read_text(errors="replace").splitlines()
    except OSError as exc:
        raise DataFormatError(f"cannot read {p}: {exc}") from exc
    if len(lines) < 6 or not lines[0].startswith("PathFileType"):
        raise DataFormatError(f"{p} is not a .trc marker file (no PathFileType header)")
    keys = lines[1].split("\t")
    vals = lines[2].split("\t")
    head = dict(zip((k.strip() for k in keys), (v.strip() for v in vals)))
    try:
        rate = float(head["DataRate"])
        units = head.get("Units", "mm")
    except (KeyError, ValueError) as exc:
        raise DataFormatError(f"{p}: header line 3 has no DataRate") from exc
    scale = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}.get(units.lower())
    if scale is None:
        raise DataFormatError(f"{p}: unknown length unit {units!r} (mm, cm or m)")
    names = [n.strip() for n in lines[3].split("\t")[2:] if n.strip()]
    # row by row, not numpy's loaders: exporters leave a missing marker's cells empty and drop the
    # trailing ones, so rows are shorter than the header, which loadtxt/genfromtxt refuse or skip
    rows = []
    for k, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        cells = line.split("\t")
        try:
            row = [float(c) if c.strip() else math.nan for c in cells[: 2 + 3 * len(names)]]
        except ValueError:
            raise DataFormatError(f"{p}: line {k} is not numeric: {line[:60]!r}") from None
        row += [math.nan] * (2 + 3 * len(names) - len(row))  # trailing empty cells: missing markers
        rows.append(row)
    if not rows:
        raise DataFormatError(f"{p}: no frames")
    data = np.array(rows)
    t = data[:, 1]
    markers = {n: data[:, 2 + 3 * i : 5 + 3 * i] * scale for i, n in enumerate(names)}
    return MarkerData(t_s=t, rate_hz=rate, markers=markers, units=units)


def vertical_force_axis(path: str | Path) -> int:
    """The lab axis (0, 1, 2 for X, Y, Z) of a force file's vertical: the component whose mean is largest.

    Running or standing on a plate, the vertical force averages the body weight while the
    horizontal ones (braking and propulsion, the sideways sway) average near zero.

    Raises:
        DataFormatError: not a force file, or no ``*_ground_force_v[xyz]`` columns.
    """
    cols, data = _read_storage(Path(path))
    means = []
    for axis in "xyz":
        idx = [i for i, c in enumerate(cols) if c.endswith(f"ground_force_v{axis}")]
        means.append(abs(float(np.mean(np.sum(data[:, idx], axis=1)))) if idx else 0.0)
    if max(means) == 0.0:
        raise DataFormatError(f"{path}: no *_ground_force_v[xyz] column (columns: {', '.join(cols[:6])}, ...)")
    return int(np.argmax(means))


def _read_storage(p: Path) -> tuple[list[str], FloatArray]:
    """Column names and data of an OpenSim storage file."""
    try:
        lines = p.read_text(errors="replace").splitlines()
    except OSError as exc:
        raise DataFormatError(f"cannot read {p}: {exc}") from exc
    try:
        end = next(i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader")
    except StopIteration as exc:
        raise DataFormatError(f"{p} is not an OpenSim storage file (no endheader)") from exc
    if len(lines) < end + 3:
        raise DataFormatError(f"{p}: no data after endheader")
    cols = lines[end + 1].split()
    try:
        data = np.loadtxt(lines[end + 2 :], ndmin=2)
    except ValueError as exc:
        raise DataFormatError(f"{p}: non-numeric data ({exc})") from exc
    if data.shape[1] != len(cols):
        raise DataFormatError(f"{p}: {len(cols)} column names but {data.shape[1]} columns")
    return cols, data


def read_mot_grf(path: str | Path, vertical_axis: str = "y") -> ForceData:
    """Read the vertical GRF of an OpenSim ``_grf.mot`` file (``*_ground_force_vy`` columns, Y up).

    ``vertical_axis`` names the lab's up axis (``y``, OpenSim's, or ``z``: the ``*_ground_force_vz``
    columns are read for a Z-up lab).

    Raises:
        DataFormatError: no ``endheader`` or no vertical force column.
    """
    p = Path(path)
    cols, data = _read_storage(p)
    axis = vertical_axis.lower()
    if axis not in ("x", "y", "z"):
        raise DataFormatError(f"vertical axis must be x, y or z, got {vertical_axis!r}")
    vy = [i for i, c in enumerate(cols) if c.endswith(f"ground_force_v{axis}")]
    if not vy:
        raise DataFormatError(f"{p}: no *_ground_force_v{axis} column (columns: {', '.join(cols[:6])}, ...)")
    t = data[:, cols.index("time")] if "time" in cols else data[:, 0]
    right = next((data[:, i] for i in vy if cols[i].startswith(("R_", "r_", "1_"))), None)
    left = next((data[:, i] for i in vy if cols[i].startswith(("L_", "l_", "2_"))), None)
    total = np.sum(data[:, vy], axis=1)
    if right is None or left is None or len(vy) != 2:
        right = left = None
    cop = {c[0].upper(): data[:, i] for i, c in enumerate(cols) if c.endswith("ground_force_px")}
    return ForceData(
        t_s=t, total_n=total, right_n=right, left_n=left, right_cop_x_m=cop.get("R"), left_cop_x_m=cop.get("L")
    )


def lab_axes(
    markers: MarkerData, site: str = "sacrum", marker_names: dict[str, str] | None = None, up_index: int | None = None
) -> FloatArray:
    """The lab-to-world rotation (world: x forward, y left, z up) read from the site's markers.

    Up is the lab axis ``up_index`` (0, 1, 2 for X, Y, Z: the force plate's vertical, see
    :func:`vertical_force_axis`) or, without one, the axis nearest the segment's mean up direction;
    its sign, and forward (the horizontal lab axis nearest the segment's mean forward direction),
    come from the markers.

    Raises:
        DataFormatError: a marker is missing, or the segment is not upright / not facing one lab axis
            (then the file's axes cannot be told from it).
    """
    m = _site_markers(markers, site, marker_names)
    ok = np.all([np.all(np.isfinite(v), axis=1) for v in m.values()], axis=0)
    if ok.sum() < 16:
        raise DataFormatError(f"site {site}: fewer than 16 frames with every marker present")
    _, rot = _frames(site, {k: v[ok] for k, v in m.items()})

    def axis(mean: FloatArray, what: str, exclude: int | None = None, index: int | None = None) -> FloatArray:
        v = mean.copy()
        if exclude is not None:
            v[exclude] = 0.0
        v /= np.linalg.norm(v) or 1.0
        k = int(np.argmax(np.abs(v))) if index is None else index
        # with the axis given, only its sign is asked of the markers (a trunk leaning 60 deg still tells it)
        if abs(v[k]) < (AXIS_MIN_COSINE if index is None else 0.5):
            raise DataFormatError(
                f"site {site}: the segment's mean {what} direction ({', '.join(f'{c:+.2f}' for c in v)} in the lab's "
                "X, Y, Z) is near no lab axis: the file's axes cannot be told"
            )
        unit = np.zeros(3)
        unit[k] = np.sign(v[k])
        return unit

    up = axis(rot[:, :, 2].mean(axis=0), "up", index=up_index)
    fwd = axis(rot[:, :, 0].mean(axis=0), "forward", exclude=int(np.flatnonzero(up)[0]))
    return np.stack([fwd, np.cross(up, fwd), up])


def _normalised(name: str) -> str:
    return "".join(ch for ch in name.rsplit(":", 1)[-1].upper() if ch.isalnum())


def site_marker_names(markers: MarkerData, site: str, marker_names: dict[str, str] | None = None) -> dict[str, str]:
    """The file's name of each of the site's markers: the alias given, the standard name, or one synonym.

    A standard name the file lacks, with no alias given, is looked up in :data:`MARKER_SYNONYMS`;
    it is taken only when exactly one of the file's markers is a synonym (two would be a guess).
    A name that cannot be resolved stays as the standard one (the caller reports it missing).
    """
    if site not in SITE_MARKERS:
        raise DataFormatError(f"site must be one of {sorted(SITE_MARKERS)}, got {site!r}")
    alias = marker_names or {}
    out = {}
    for std in SITE_MARKERS[site]:
        name = alias.get(std, std)
        if name not in markers.markers and std not in alias:
            found = [m for m in markers.markers if _normalised(m) in MARKER_SYNONYMS.get(std, frozenset())]
            if len(found) == 1:
                name = found[0]
        out[std] = name
    return out


def _site_markers(markers: MarkerData, site: str, marker_names: dict[str, str] | None) -> dict[str, FloatArray]:
    """The site's markers under their standard names; the missing ones named in the error."""
    wanted = site_marker_names(markers, site, marker_names)
    missing = [
        f"{std}" + (f" (as {name})" if name != std else "")
        for std, name in wanted.items()
        if name not in markers.markers
    ]
    if missing:
        have = ", ".join(sorted(markers.markers))
        raise DataFormatError(f"site {site} needs markers {', '.join(missing)}, not in the file (it has: {have})")
    return {std: markers.markers[name] for std, name in wanted.items()}


def _fill_gaps(t: FloatArray, x: FloatArray, max_gap_s: float) -> tuple[FloatArray, FloatArray]:
    """Cubic interpolation across NaN runs up to ``max_gap_s``; returns (filled, still-missing mask)."""
    bad = ~np.all(np.isfinite(x), axis=1)
    if not bad.any():
        return x, bad
    good = ~bad
    if good.sum() < 4:
        return x, bad
    spline = scipy.interpolate.CubicSpline(t[good], x[good], axis=0, extrapolate=False)
    out = x.copy()
    missing = bad.copy()
    # runs of missing frames
    edges = np.flatnonzero(np.diff(np.r_[0, bad.astype(int), 0]))
    for start, stop in zip(edges[::2], edges[1::2]):
        inside = start > 0 and stop < len(t)
        if inside and t[stop] - t[start - 1] <= max_gap_s:
            out[start:stop] = spline(t[start:stop])
            missing[start:stop] = False
    return out, missing


def _frames(site: str, m: dict[str, FloatArray]) -> tuple[FloatArray, FloatArray]:
    """Sensor position (N, 3) and rotation matrices (N, 3, 3), columns = sensor axes in lab coordinates."""
    if site == "sacrum":
        mid_asis = 0.5 * (m["RASI"] + m["LASI"])
        mid_psis = 0.5 * (m["RPSI"] + m["LPSI"])
        pos = mid_psis
        fwd = mid_asis - mid_psis
        left = m["LASI"] - m["RASI"]
    else:
        pos = m["C7"]
        fwd = m["CLAV"] - m["C7"]
        left = m["LACR"] - m["RACR"]
    y = left / np.linalg.norm(left, axis=1, keepdims=True)
    z = np.cross(fwd, y)
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    x = np.cross(y, z)
    return pos, np.stack([x, y, z], axis=2)


def virtual_imu(
    markers: MarkerData,
    site: str = "sacrum",
    cutoff_hz: float = 12.0,
    max_gap_s: float = 0.1,
    marker_names: dict[str, str] | None = None,
    lab_to_world: FloatArray | None = None,
) -> VirtualImu:
    """The specific force, angular velocity and orientation an IMU at ``site`` would report.

    Args:
        markers: the marker file's content.
        site: ``sacrum`` (mid-PSIS, pelvis frame) or ``c7`` (upper back, upper-trunk frame).
        cutoff_hz: zero-lag low-pass of the positions before differentiation (Hz).
        max_gap_s: longest marker gap filled by interpolation (s).
        marker_names: the site's standard marker names -> the file's names, for other marker sets.
        lab_to_world: the lab's axes in the world (rows: forward, left, up); None reads them from
            the markers (:func:`lab_axes`).

    Raises:
        DataFormatError: a marker of the site is missing (named), too few frames, or the lab's axes
            cannot be told from the markers.
    """
    site_markers = _site_markers(markers, site, marker_names)
    to_world = lab_axes(markers, site, marker_names) if lab_to_world is None else np.asarray(lab_to_world, dtype=float)
    up_lab = to_world[2]
    t = markers.t_s
    if len(t) < 16:
        raise DataFormatError(f"{len(t)} frames: too few for a virtual IMU")
    dt = 1.0 / markers.rate_hz
    lost = np.zeros(len(t), dtype=bool)
    m = {}
    for std, xyz in site_markers.items():
        filled, miss = _fill_gaps(t, xyz, max_gap_s)
        m[std] = filled
        lost |= miss
    # long gaps: filter and differentiate each complete run separately, leave the gap out
    edges = np.flatnonzero(np.diff(np.r_[1, lost.astype(int), 1]))  # starts and stops of good runs
    runs = [(a, b) for a, b in zip(edges[::2], edges[1::2]) if b - a >= 16]
    gaps = []
    prev = 0
    for a, b in runs:
        if a > prev:
            gaps.append((float(t[max(prev - 1, 0)]), float(t[min(a, len(t) - 1)])))
        prev = b
    if prev < len(t):
        gaps.append((float(t[max(prev - 1, 0)]), float(t[-1])))
    if not runs:
        raise DataFormatError(f"site {site}: no run of 16 frames with every marker present")
    nyq = 0.5 * markers.rate_hz
    sos = scipy.signal.butter(2, min(cutoff_hz, 0.9 * nyq) / nyq, output="sos")  # 2nd order twice = 4th, zero lag
    out_t, out_f, out_w, out_q = [], [], [], []
    for a, b in runs:
        seg = {k: scipy.signal.sosfiltfilt(sos, v[a:b], axis=0) for k, v in m.items()}
        pos, rot = _frames(site, seg)
        acc = np.gradient(np.gradient(pos, dt, axis=0), dt, axis=0)
        f_lab = acc + G * up_lab  # specific force: a - g, with g = -G along the lab's up
        f_sensor = np.einsum("nji,nj->ni", rot, f_lab)  # R^T f
        # angular velocity in the sensor frame: log(R_k^T R_k+1)/dt at midpoints, then to the samples
        r = Rotation.from_matrix(rot)
        rel = (r[:-1].inv() * r[1:]).as_rotvec() / dt
        w = np.empty((len(pos), 3))
        w[1:-1] = 0.5 * (rel[:-1] + rel[1:])
        w[0], w[-1] = rel[0], rel[-1]
        world = Rotation.from_matrix(np.einsum("ij,njk->nik", to_world, rot))
        out_t.append(t[a:b])
        out_f.append(f_sensor)
        out_w.append(w)
        out_q.append(world.as_quat())
    return VirtualImu(
        t_s=np.concatenate(out_t),
        accel_mps2=np.concatenate(out_f),
        gyro_radps=np.concatenate(out_w),
        orientation_xyzw=np.concatenate(out_q),
        site=site,
        gaps=gaps,
    )
