"""Every runner, speed and site: marker import, stance events, foot labels, event timing calibration."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from running_load.cli import import_csv, import_trc, reprocess_bag
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.io.bags import bag_topics
from running_load.io.trc import read_trc, virtual_imu
from running_load.signal.synthetic import running_stream

REPO = Path(__file__).resolve().parents[2]
SAMPLES = sorted((REPO / "data" / "sample").glob("*.csv"))


def _write_trc(path: Path, t: np.ndarray, markers: dict[str, np.ndarray]) -> None:
    """An OpenSim .trc (mm, lab X forward, Y up, Z right)."""
    names = list(markers)
    head = [
        "PathFileType\t4\t(X/Y/Z)\tsynthetic",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{1 / (t[1] - t[0]):.0f}\t{1 / (t[1] - t[0]):.0f}\t{len(t)}\t{len(names)}\tmm\t100\t1\t{len(t)}",
        "Frame#\tTime\t" + "\t\t\t".join(names),
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(len(names))),
    ]
    rows = []
    for k in range(len(t)):
        cells = [str(k + 1), f"{t[k]:.5f}"]
        for n in names:
            cells += ["" if not np.isfinite(v) else f"{v * 1e3:.4f}" for v in markers[n][k]]
        rows.append("\t".join(cells))
    path.write_text("\n".join(head + [""] + rows) + "\n")


def _pelvis(t: np.ndarray, bounce_m: float, freq_hz: float, yaw_radps: float) -> dict[str, np.ndarray]:
    """Four pelvis markers of a pelvis that bounces vertically and turns about the vertical at a constant rate."""
    yaw = yaw_radps * t
    centre = np.c_[np.zeros_like(t), 1.0 + bounce_m * np.sin(2 * np.pi * freq_hz * t), np.zeros_like(t)]
    local = {
        "RASI": (0.1, 0.0, 0.12),
        "LASI": (0.1, 0.0, -0.12),
        "RPSI": (-0.08, 0.02, 0.05),
        "LPSI": (-0.08, 0.02, -0.05),
    }
    out = {}
    for name, (x, y, z) in local.items():
        # yaw about lab Y (up): x' = x cos + z sin, z' = -x sin + z cos
        # (right-handed: +yaw turns X toward -Z, i.e. left)
        out[name] = (
            centre + np.c_[x * np.cos(yaw) + z * np.sin(yaw), np.full_like(t, y), -x * np.sin(yaw) + z * np.cos(yaw)]
        )
    return out


def test_virtual_imu_is_the_markers_physics(tmp_path: Path) -> None:
    """Specific force = g + the marker acceleration, in the pelvis frame; yaw rate from the frames."""
    t = np.arange(0, 4.0, 0.01)
    bounce, freq, yaw_rate = 0.04, 2.0, 0.5
    path = tmp_path / "p.trc"
    _write_trc(path, t, _pelvis(t, bounce, freq, yaw_rate))
    imu = virtual_imu(read_trc(path), "sacrum", cutoff_hz=12.0)
    inner = (imu.t_s > 0.5) & (imu.t_s < 3.5)  # away from the filter's edges
    expected_z = G - bounce * (2 * np.pi * freq) ** 2 * np.sin(2 * np.pi * freq * imu.t_s)
    # the pelvis frame is tilted by the PSIS being 2 cm above the ASIS: the vertical splits over x and z
    vertical = np.linalg.norm(imu.accel_mps2[inner][:, [0, 2]], axis=1) * np.sign(imu.accel_mps2[inner][:, 2])
    np.testing.assert_allclose(vertical, expected_z[inner], atol=0.05)
    assert np.max(np.abs(imu.accel_mps2[inner, 1])) < 0.05  # nothing sideways
    up = np.mean(imu.accel_mps2[inner], axis=0) / np.linalg.norm(np.mean(imu.accel_mps2[inner], axis=0))
    np.testing.assert_allclose(imu.gyro_radps[inner] @ up, yaw_rate, atol=1e-3)  # yaw rate about the vertical
    # the orientation maps the sensor's specific force to +g along world z
    from scipy.spatial.transform import Rotation

    world = Rotation.from_quat(imu.orientation_xyzw[inner]).apply(imu.accel_mps2[inner])
    np.testing.assert_allclose(world[:, 2], expected_z[inner], atol=0.05)


def test_marker_gaps_short_filled_long_reported(tmp_path: Path, capsys) -> None:
    t = np.arange(0, 4.0, 0.01)
    markers = _pelvis(t, 0.04, 2.0, 0.0)
    markers["RASI"][100:105] = np.nan  # 50 ms: filled
    markers["LPSI"][250:300] = np.nan  # 0.5 s: left out
    trc = tmp_path / "g.trc"
    _write_trc(trc, t, markers)
    imu = virtual_imu(read_trc(trc), "sacrum")
    assert (
        len(imu.gaps) == 1
        and imu.gaps[0][0] == pytest.approx(2.49, abs=0.011)
        and imu.gaps[0][1] == pytest.approx(3.0, abs=0.011)
    )
    assert np.any((imu.t_s > 1.0) & (imu.t_s < 1.05)) and not np.any((imu.t_s > 2.5) & (imu.t_s < 2.99))
    # the tool names a missing marker in one line and writes nothing
    del markers["LASI"]
    _write_trc(trc, t, markers)
    mot = tmp_path / "f.mot"
    mot.write_text("name x\nendheader\ntime\tR_ground_force_vy\tL_ground_force_vy\n0.0\t700\t0\n1.0\t0\t700\n")
    rc = import_trc.main([str(trc), str(mot), "-o", str(tmp_path / "bag"), "--body-mass-kg", "70"])
    err = capsys.readouterr().err
    assert rc == 3 and "needs markers LASI" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bag").exists()
    # a cell that is no number: one line naming the line of the file
    lines = trc.read_text().splitlines()
    lines[20] = lines[20].replace("\t", "\tx", 1)
    trc.write_text("\n".join(lines) + "\n")
    rc = import_trc.main([str(trc), str(mot), "-o", str(tmp_path / "bag"), "--body-mass-kg", "70"])
    err = capsys.readouterr().err
    assert rc == 3 and "line 21 is not numeric" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit) as exc:
        import_trc.main([str(trc), str(mot), "-o", str(tmp_path / "bag"), "--body-mass-kg", "70", "--max-gap-s", "-1"])
    assert exc.value.code == 2 and "--max-gap-s must be >= 0" in capsys.readouterr().err


def test_other_labs_marker_names_are_recognised(tmp_path: Path, capsys) -> None:
    """R.ASIS-style and CAST names, with a Vicon ``Subject:`` prefix, give the same virtual IMU.

    Two candidates do not.
    """
    t = np.arange(0, 4.0, 0.01)
    markers = _pelvis(t, 0.04, 2.0, 0.3)
    std_trc, other_trc = tmp_path / "std.trc", tmp_path / "other.trc"
    _write_trc(std_trc, t, markers)
    renamed = {"RASI": "Runner:R.ASIS", "LASI": "Runner:L.ASIS", "RPSI": "Runner:RIPS", "LPSI": "Runner:L_PSIS"}
    _write_trc(other_trc, t, {renamed[k]: v for k, v in markers.items()})
    ref, other = virtual_imu(read_trc(std_trc), "sacrum"), virtual_imu(read_trc(other_trc), "sacrum")
    np.testing.assert_array_equal(ref.accel_mps2, other.accel_mps2)
    np.testing.assert_array_equal(ref.gyro_radps, other.gyro_radps)
    mot = tmp_path / "f.mot"
    rows = "".join(
        f"{k * 0.001:.3f}\t{700.0 if (k // 300) % 2 else 0.0}\t{0.0 if (k // 300) % 2 else 700.0}\n"
        for k in range(4000)
    )
    mot.write_text("name x\nendheader\ntime\tR_ground_force_vy\tL_ground_force_vy\n" + rows)
    rc = import_trc.main([str(other_trc), str(mot), "-o", str(tmp_path / "bag"), "--body-mass-kg", "70"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "RASI = Runner:R.ASIS" in err and "RPSI = Runner:RIPS" in err and "LPSI = Runner:L_PSIS" in err
    # two of the file's markers could be the right ASIS: no guess, the marker is named missing
    markers2 = {renamed[k]: v for k, v in markers.items()}
    markers2["RASIS"] = markers["RASI"]
    _write_trc(other_trc, t, markers2)
    rc = import_trc.main([str(other_trc), str(mot), "-o", str(tmp_path / "bag2"), "--body-mass-kg", "70"])
    err = capsys.readouterr().err
    assert rc == 3 and "needs markers RASI" in err and not (tmp_path / "bag2").exists()


def test_import_trc_writes_imu_and_force_per_foot(hamner: Path, tmp_path: Path) -> None:
    bag = tmp_path / "run"
    rc = import_trc.main([
        str(hamner / "subject01" / "Run_4.trc"),
        str(hamner / "subject01" / "Run_4_grf.mot"),
        "-o",
        str(bag),
        "--site",
        "c7",
        "--body-mass-kg",
        "72.84",
    ])
    assert rc == 0
    topics = {t.name: t for t in bag_topics(bag)}
    assert set(topics) == {"imu", "force_plate", "force_plate/left", "force_plate/right"}
    assert topics["imu"].count > 400 and topics["force_plate"].count == topics["force_plate/left"].count > 4000
    out = tmp_path / "out"
    params = tmp_path / "site.yaml"
    params.write_text("stance_detector:\n  ros__parameters:\n    sensor_site: upper_back\n")
    assert (
        reprocess_bag.main([
            str(bag),
            "-o",
            str(out),
            "--reference-topic",
            "force_plate",
            "--body-mass-kg",
            "72.84",
            "--params-file",
            str(params),
        ])
        == 0
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stance_f1"] >= 0.95 and metrics["grf_rmse_bw_median"] < 0.2
    # the split plate's feet against the labels (the first two steps are never labelled)
    assert metrics["n_foot_reference_contacts"] >= 12 and metrics["foot_label_accuracy"] == 1.0
    assert metrics["foot_label_coverage"] >= 0.8
    feet = [row.split(",")[2] for row in (out / "steps.csv").read_text().splitlines()[1:]]
    assert feet[:2] == ["", ""] and set(feet[2:]) == {"L", "R"}


def test_import_csv_writes_each_foot_force(tmp_path: Path, capsys) -> None:
    s = running_stream(duration_s=6.0)
    left = np.where(np.arange(len(s.t_s)) % 2 == 0, s.grf_per_kg * 70.0, 0.0)
    rows = ["time_s,acc_x,acc_y,acc_z,force_z,force_left_z,force_right_z"]
    rows += [
        f"{t:.4f},{a[0]:.4f},{a[1]:.4f},{a[2]:.4f},{f * 70:.3f},{fl:.3f},{f * 70 - fl:.3f}"
        for t, a, f, fl in zip(s.t_s, s.accel_mps2, s.grf_per_kg, left)
    ]
    csv = tmp_path / "feet.csv"
    csv.write_text("\n".join(rows) + "\n")
    assert import_csv.main([str(csv), "-o", str(tmp_path / "bag")]) == 0
    topics = {t.name: t.count for t in bag_topics(tmp_path / "bag")}
    assert topics == {
        "imu": len(s.t_s),
        "force_plate": len(s.t_s),
        "force_plate/left": len(s.t_s),
        "force_plate/right": len(s.t_s),
    }
    assert "force_plate/left" in capsys.readouterr().out
    # one foot column alone is refused with the reason
    (tmp_path / "one.csv").write_text("time_s,acc_x,acc_y,acc_z,force_left_z\n0,0,0,9.8,0\n0.002,0,0,9.8,0\n")
    assert import_csv.main([str(tmp_path / "one.csv"), "-o", str(tmp_path / "b2")]) == 3
    assert "force_left_z without its pair" in capsys.readouterr().err


def _bag_arrays(bag: Path) -> dict[str, np.ndarray]:
    from running_load.io.bags import bag_reader

    out: dict[str, list] = {}
    with bag_reader(bag) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "imu":
                a, w, q = msg.linear_acceleration, msg.angular_velocity, msg.orientation
                out.setdefault("imu", []).append([a.x, a.y, a.z, w.x, w.y, w.z, q.x, q.y, q.z, q.w])
            else:
                out.setdefault(conn.topic, []).append(msg.wrench.force.z)
    return {k: np.array(v) for k, v in out.items()}


def test_import_trc_reads_the_labs_axes_from_the_files(hamner: Path, tmp_path: Path, capsys) -> None:
    """A Z-up lab, a runner facing -X and a plate reporting the action: the same bag as OpenSim's axes give."""
    trc, mot = hamner / "subject01" / "Run_3.trc", hamner / "subject01" / "Run_3_grf.mot"
    # new lab (x', y', z') = (-x, z, y) of OpenSim's (a proper rotation: forward is -X', up is +Z')
    lines = trc.read_text().splitlines()
    rows = []
    for line in lines[5:]:
        cells = line.split("\t")
        for k in range(2, len(cells) - 2, 3):
            x, y, z = cells[k : k + 3]
            cells[k : k + 3] = [repr(-float(x)) if x.strip() else x, z, y]
        rows.append("\t".join(cells))
    (tmp_path / "z.trc").write_text("\n".join(lines[:5] + rows) + "\n")
    text = mot.read_text().splitlines()
    end = next(i for i, ln in enumerate(text) if ln.strip() == "endheader")
    cols = text[end + 1].split()
    data = np.loadtxt(text[end + 2 :], ndmin=2)
    new = data.copy()
    for i, c in enumerate(cols):
        if "ground_force_v" in c:
            base = c[:-1]
            # the new lab's axes, and the plate's sign turned (it reports the force on it)
            new[:, i] = -{
                "x": -data[:, cols.index(base + "x")],
                "y": data[:, cols.index(base + "z")],
                "z": data[:, cols.index(base + "y")],
            }[c[-1]]
    np.savetxt(
        tmp_path / "z.mot", new, delimiter="\t", header="\n".join(text[: end + 1]) + "\n" + "\t".join(cols), comments=""
    )
    args = ["--site", "sacrum", "--body-mass-kg", "72.84"]
    assert import_trc.main([str(trc), str(mot), "-o", str(tmp_path / "a"), *args]) == 0
    capsys.readouterr()
    assert import_trc.main([str(tmp_path / "z.trc"), str(tmp_path / "z.mot"), "-o", str(tmp_path / "b"), *args]) == 0
    err = capsys.readouterr().err
    assert "up is +Z and forward -X" in err and "its sign is turned" in err
    a, b = _bag_arrays(tmp_path / "a"), _bag_arrays(tmp_path / "b")
    assert set(a) == set(b) == {"imu", "force_plate", "force_plate/left", "force_plate/right"}
    np.testing.assert_allclose(b["imu"][:, :6], a["imu"][:, :6], atol=1e-6)  # the sensor sees the same body
    # the world frame (x forward, z up) is the same: the quaternions agree up to their sign
    assert np.min(np.abs(np.sum(a["imu"][:, 6:] * b["imu"][:, 6:], axis=1))) > 1 - 1e-9
    for topic in ("force_plate", "force_plate/left", "force_plate/right"):
        np.testing.assert_allclose(b[topic], a[topic], atol=1e-3)
