"""The fault catalogue, offline side (docs/reliability.md): the core and reprocess_bag on hostile data.

Each case asserts the documented behaviour: a specific error, or a counted drop, and every step that
the clean part of the data holds.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import tree_digest, zero_lag_settings

from running_load.cli import reprocess_bag
from running_load.pipeline.config import detector_settings, load_model
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.io.bags import (
    IMU_TYPE,
    TYPESTORE,
    atomic_bag_writer,
    bag_topics,
    imu_message,
    write_recording_bag,
)
from running_load.offline.reprocess import ReprocessOptions, reprocess
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.signal.stance import StanceFlag
from running_load.signal.synthetic import running_stream

START = 1_700_000_000.0


def _touchdowns(
    t: np.ndarray, acc: np.ndarray, settings: DetectorSettings | None = None, flush: bool = True
) -> list[float]:
    """The detector's touch-downs; ``flush=False``: as a live node and the offline tools (nothing at the end)."""
    det = StanceDetector(settings or DetectorSettings())
    found = det.push_many(t, acc)
    return [d.stance.touchdown_s for d in found + (det.flush() if flush else [])]


def _write_imu(
    path: Path,
    t_ns: np.ndarray,
    acc: np.ndarray,
    cov0: np.ndarray | None = None,
    frames: dict[int, str] | None = None,
    storage: str = "mcap",
) -> Path:
    with atomic_bag_writer(path, storage) as w:
        c = w.add_connection("imu", IMU_TYPE, typestore=TYPESTORE)
        for k in range(len(t_ns)):
            frame = (frames or {}).get(k, "imu")
            msg = imu_message(int(t_ns[k]), tuple(acc[k]), frame, float(cov0[k]) if cov0 is not None else 0.0)
            w.write(c, max(int(t_ns[k]), k), TYPESTORE.serialize_cdr(msg, IMU_TYPE))
    return path


@pytest.fixture(scope="module")
def stream():
    s = running_stream(duration_s=20.0, start_s=START, seed=11)
    return s, np.round(s.t_s * 1e9).astype(np.int64)


def test_zero_stamps_and_unreported_covariance_are_refused_and_counted(stream, tmp_path: Path) -> None:
    s, t_ns = stream
    n1, n2 = 1500, 3000
    stamps = t_ns.copy()
    stamps[:n1] = 0
    cov = np.zeros(len(t_ns))
    cov[n1:n2] = -1.0  # REP-145: this sensor does not report acceleration
    res = reprocess(
        _write_imu(tmp_path / "b", stamps, s.accel_mps2, cov),
        None,
        DetectorSettings(),
        load_model({"model": "direct"}),
        70.0,
    )
    assert res.counters["rejected_zero_stamp"] == n1 and res.counters["rejected_covariance_not_reported"] == n2 - n1
    clean = _touchdowns(t_ns[n2:] * 1e-9, s.accel_mps2[n2:], flush=False)
    assert [st.stance.touchdown_s for st in res.steps] == pytest.approx(clean, abs=1e-6) and len(clean) >= 30


def test_a_10_mb_frame_id_is_carried_cut_to_256_characters(stream, tmp_path: Path) -> None:
    s, t_ns = stream
    bag = _write_imu(tmp_path / "b", t_ns[:3000], s.accel_mps2[:3000], frames={0: "x" * 10_000_000})
    res = reprocess(bag, tmp_path / "out", DetectorSettings(), load_model({"model": "direct"}), 70.0)
    assert res.frame_id == "x" * 256
    assert len(res.steps) == len(_touchdowns(t_ns[:3000] * 1e-9, s.accel_mps2[:3000], flush=False)) >= 5
    assert (tmp_path / "out").stat().st_size < 10_000_000 or sum(
        p.stat().st_size for p in (tmp_path / "out").rglob("*")
    ) > 0


@pytest.mark.parametrize("rate_hz", [100.0, 200.0, 1000.0, 2000.0])
def test_other_sample_rates_find_every_step(rate_hz: float) -> None:
    s = running_stream(duration_s=15.0, rate_hz=rate_hz, seed=3)
    found = np.array(_touchdowns(s.t_s, s.accel_mps2, zero_lag_settings()))
    truth = s.touchdowns_s[(s.touchdowns_s > 1.5) & (s.touchdowns_s < 14.5)]
    err = np.array([np.min(np.abs(found - x)) for x in truth])
    assert len(truth) >= 35 and np.all(err < (0.06 if rate_hz < 200 else 0.01)), err.max()


def test_jitter_and_dropped_messages_lose_no_step() -> None:
    s = running_stream(duration_s=15.0, seed=4)
    rng = np.random.default_rng(0)
    t = s.t_s + rng.uniform(-0.0008, 0.0008, len(s.t_s))  # arrival-order jitter of stamps, < 1 ms
    keep = rng.random(len(t)) > 0.05  # 5 % of the messages lost
    det = StanceDetector(zero_lag_settings())
    found = np.array([d.stance.touchdown_s for d in det.push_many(t[keep], s.accel_mps2[keep]) + det.flush()])
    truth = s.touchdowns_s[(s.touchdowns_s > 1.5) & (s.touchdowns_s < 14.5)]
    assert all(np.min(np.abs(found - x)) < 0.01 for x in truth)
    assert det.counters.dropped_out_of_order + det.counters.dropped_duplicate < 0.01 * len(t)


@pytest.mark.parametrize("gap_s", [0.05, 0.1, 0.25, 0.5])
def test_gaps_drop_only_the_stance_they_cut(gap_s: float) -> None:
    s = running_stream(duration_s=15.0, seed=5)
    at = 8.0
    keep = (s.t_s < at) | (s.t_s >= at + gap_s)
    det = StanceDetector(zero_lag_settings())
    found = np.array([d.stance.touchdown_s for d in det.push_many(s.t_s[keep], s.accel_mps2[keep]) + det.flush()])
    truth = s.touchdowns_s[(s.touchdowns_s > 1.5) & (s.touchdowns_s < 14.5)]
    # every contact that lies clear of the gap (and of the detector's 1 s re-learning after a long one) is found
    clear = [x for x in truth if x < at - 0.5 or x > at + gap_s + (1.5 if gap_s > 0.2 else 0.5)]
    assert all(np.min(np.abs(found - x)) < 0.01 for x in clear)
    assert not any(at - 0.05 < x < at + gap_s for x in found)  # nothing invented inside the gap
    assert det.counters.gaps >= 1


@pytest.mark.parametrize("range_g", [8.0, 16.0])
def test_saturation_flags_clipped_stances_and_refuses_mostly_clipped_ones(range_g: float) -> None:
    s = running_stream(duration_s=12.0, seed=6)
    acc = s.accel_mps2.copy()
    acc[:, 2] = G + (acc[:, 2] - G) * (range_g / 1.2)  # impacts that reach beyond the range
    acc = np.clip(acc, -range_g * G, range_g * G)
    det = StanceDetector(detector_settings({"accel_range_g": range_g}))
    detected = det.push_many(s.t_s, acc) + det.flush()
    assert len(detected) >= 25 and sum(bool(d.stance.flags & StanceFlag.CLIPPED) for d in detected) >= 20
    from running_load.pipeline.steps import estimate_detected

    for d in detected:
        step = estimate_detected(d, load_model({}), 70.0)
        if step.features is None:
            assert "sensor range" in step.error  # refused with its reason, not a wrong number
        else:
            assert np.all(np.isfinite(step.estimate.grf_per_kg)) and step.flags & StanceFlag.CLIPPED


# ---------------------------------------------------------------- bags that fight back


@pytest.fixture(scope="module")
def small_bags(tmp_path_factory, stream) -> dict[str, Path]:
    s, t_ns = stream
    root = tmp_path_factory.mktemp("bags")
    force = (
        700.0 * np.clip(np.sin(np.pi * ((s.t_s - START) % 0.36) / 0.24), 0, None) * (((s.t_s - START) % 0.36) < 0.24)
    )
    return {
        st: write_recording_bag(root / st, s.t_s[:3000], s.accel_mps2[:3000], force[:3000], storage=st) and root / st
        for st in ("mcap", "sqlite3")
    }


def _data_file(bag: Path) -> Path:
    return next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))


def _run_cli(args: list[str], capsys) -> tuple[int, str]:
    rc = reprocess_bag.main(args)
    return rc, capsys.readouterr().err.strip()


def _assert_complete_or_absent(out: Path) -> bool:
    if not out.exists():
        return False
    assert {t.name for t in bag_topics(out / "bag")} >= {"imu", "stance", "step"}
    assert (out / "steps.csv").exists() and (out / "report" / "summary.md").exists()
    return True


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_truncated_at_20_points(storage: str, small_bags: dict[str, Path], tmp_path: Path, capsys) -> None:
    src = small_bags[storage]
    full = _data_file(src).read_bytes()
    outcomes = []
    for k, frac in enumerate(np.linspace(0.02, 0.98, 20)):
        bad = tmp_path / f"t{k}"
        shutil.copytree(src, bad)
        _data_file(bad).write_bytes(full[: int(len(full) * frac)])
        before = tree_digest(bad)
        for keep in (False, True):
            out = tmp_path / f"o{k}{int(keep)}"
            rc, err = _run_cli([str(bad), "-o", str(out), "--no-plots", *(["--keep-going"] if keep else [])], capsys)
            assert rc in (0, 3), err
            if rc == 3:
                assert err.startswith("error:") and len(err.splitlines()) == 1 and not out.exists()
            else:
                assert keep and _assert_complete_or_absent(out)
            outcomes.append(rc)
        assert tree_digest(bad) == before
    assert not list(tmp_path.glob(".*partial*"))
    assert outcomes.count(3) >= 20  # without --keep-going every truncation is refused


def test_a_dead_recorders_mcap_is_salvaged_with_keep_going(stream, tmp_path: Path, capsys) -> None:
    """A multi-chunk MCAP without footer (the recorder died): complete chunks before the cut are used."""
    from mcap.writer import Writer as McapWriter

    s, t_ns = stream
    bag = tmp_path / "dead"
    bag.mkdir()
    msgdef, _ = TYPESTORE.generate_msgdef(IMU_TYPE)
    with open(bag / "dead_0.mcap", "wb") as fh:
        w = McapWriter(fh, chunk_size=64 * 1024)
        w.start(profile="ros2", library="test")
        schema = w.register_schema(IMU_TYPE, "ros2msg", msgdef.encode())
        chan = w.register_channel("imu", "cdr", schema)
        for k in range(len(t_ns)):
            raw = TYPESTORE.serialize_cdr(imu_message(int(t_ns[k]), tuple(s.accel_mps2[k]), "imu"), IMU_TYPE)
            w.add_message(chan, log_time=int(t_ns[k]), publish_time=int(t_ns[k]), data=bytes(raw))
        w.finish()
    data = (bag / "dead_0.mcap").read_bytes()
    (bag / "dead_0.mcap").write_bytes(data[: int(len(data) * 0.7)])  # no summary, no footer
    rc, err = _run_cli([str(bag), "-o", str(tmp_path / "o1"), "--no-plots"], capsys)
    assert rc == 3 and "cannot read bag" in err
    rc, err = _run_cli([str(bag), "-o", str(tmp_path / "out"), "--no-plots", "--keep-going"], capsys)
    assert rc == 0, err
    res = reprocess(
        bag, None, DetectorSettings(), load_model({"model": "direct"}), 70.0, ReprocessOptions(keep_going=True)
    )
    assert res.counters["salvaged_truncated_bag"] == 1
    clean = _touchdowns(t_ns * 1e-9, s.accel_mps2, flush=False)
    got = [st.stance.touchdown_s for st in res.steps]
    assert got == pytest.approx(clean[: len(got)], abs=1e-6)  # the same steps, up to the cut
    assert len(got) >= 0.6 * len(clean)


@pytest.mark.slow
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_byte_flips_never_crash_nor_damage(storage: str, small_bags: dict[str, Path], tmp_path: Path, capsys) -> None:
    src = small_bags[storage]
    full = bytearray(_data_file(src).read_bytes())
    codes = []
    for seed in range(50):  # 50 seeds per storage: 100 in all
        rng = random.Random(seed)
        bad = tmp_path / f"f{seed}"
        shutil.copytree(src, bad)
        data = bytearray(full)
        for _ in range(rng.randint(1, 16)):
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        _data_file(bad).write_bytes(bytes(data))
        before = tree_digest(bad)
        out = tmp_path / f"o{seed}"
        rc, err = _run_cli([str(bad), "-o", str(out), "--no-plots", *(["--keep-going"] if seed % 2 else [])], capsys)
        assert rc in (0, 3), err
        if rc == 3:
            assert err.startswith("error:") and len(err.splitlines()) == 1 and not out.exists()
        else:
            assert _assert_complete_or_absent(out)
        assert tree_digest(bad) == before
        codes.append(rc)
        shutil.rmtree(bad)
    assert not list(tmp_path.glob(".*partial*"))


def test_missing_metadata_and_unknown_type(small_bags: dict[str, Path], tmp_path: Path, capsys) -> None:
    bad = tmp_path / "nometa"
    shutil.copytree(small_bags["mcap"], bad)
    (bad / "metadata.yaml").unlink()
    rc, err = _run_cli([str(bad), "-o", str(tmp_path / "o"), "--no-plots"], capsys)
    assert rc == 3 and "metadata" in err and len(err.splitlines()) == 1
    rc, err = _run_cli([str(bad), "-o", str(tmp_path / "o1"), "--no-plots", "--keep-going"], capsys)
    assert rc == 0 and "salvaged" in (tmp_path / "o1" / "report" / "summary.md").read_text() + err, err
    # a vendor type the typestore does not know, described by the bag itself, is listed, not fatal
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    vendor_store = get_typestore(Stores.ROS2_JAZZY)
    vendor_store.register(get_types_from_msg("uint8[] payload\n", "vendor_msgs/msg/Packet"))
    vendor = tmp_path / "vendor"
    with atomic_bag_writer(vendor) as w:
        c = w.add_connection("vest/raw", "vendor_msgs/msg/Packet", typestore=vendor_store)
        packet = vendor_store.types["vendor_msgs/msg/Packet"](payload=np.frombuffer(b"ab", dtype=np.uint8))
        w.write(c, 1, vendor_store.serialize_cdr(packet, "vendor_msgs/msg/Packet"))
    rc, err = _run_cli([str(vendor), "-o", str(tmp_path / "o2")], capsys)
    assert rc == 3 and "vest/raw (vendor_msgs/msg/Packet)" in err


def _long_bag(path: Path) -> Path:
    s = running_stream(duration_s=60.0, start_s=START, seed=12)
    write_recording_bag(path, s.t_s, s.accel_mps2)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_killed_runs_leave_a_complete_output_or_none(sig: int, tmp_path: Path) -> None:
    bag = _long_bag(tmp_path / "long")
    before = tree_digest(bag)
    rng = random.Random(int(sig))
    results = []
    for k in range(4):
        out = tmp_path / f"out{k}"
        proc = subprocess.Popen(
            [sys.executable, "-m", "running_load.cli.reprocess_bag", str(bag), "-o", str(out), "--no-plots"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env=dict(os.environ),
        )
        time.sleep(rng.uniform(0.5, 6.0))
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)  # drains stderr: a full pipe must not stall the run
        rc = proc.returncode
        complete = _assert_complete_or_absent(out)
        results.append((rc, complete))
        if sig == signal.SIGTERM and rc != 0:
            # 143: the handler unwound; -15: the signal came while the interpreter was still starting,
            # before main() installed the handler and so before anything was written
            assert rc in (128 + signal.SIGTERM, -signal.SIGTERM), (rc, err.decode(errors="replace")[-3000:])
            assert not list(tmp_path.glob(f".{out.name}.partial*"))  # nothing left behind either way
    assert tree_digest(bag) == before
    # a later run removes what a SIGKILL left and completes
    final = tmp_path / "out0"
    shutil.rmtree(final, ignore_errors=True)
    assert (
        subprocess.run(
            [sys.executable, "-m", "running_load.cli.reprocess_bag", str(bag), "-o", str(final), "--no-plots"],
            capture_output=True,
            timeout=300,
            env=dict(os.environ),
        ).returncode
        == 0
    )
    assert _assert_complete_or_absent(final) and not list(tmp_path.glob(".out0.partial*"))
    assert any(not c for _, c in results), results  # at least one run was really interrupted
    if sig == signal.SIGTERM:
        assert any(rc == 128 + signal.SIGTERM for rc, _ in results), results  # and the handler did the cleanup


def test_a_sigterm_during_an_import_still_exits_143(tmp_path: Path, monkeypatch) -> None:
    """A SIGTERM while a C extension initialises.

    (numpy's, scipy's) comes back as ImportError around the handler's exit (CI once).
    """
    import importlib.abc
    import importlib.machinery

    from running_load.cli import reprocess_bag as rb

    class _SigtermWhileImporting(importlib.abc.MetaPathFinder, importlib.abc.Loader):
        def find_spec(self, name, path, target=None):  # noqa: ANN001, ANN201
            return importlib.machinery.ModuleSpec(name, self) if name == "running_load.pipeline.config" else None

        def create_module(self, spec):  # noqa: ANN001, ANN201
            return None

        def exec_module(self, module) -> None:  # noqa: ANN001
            try:
                rb._terminate(signal.SIGTERM, None)  # the handler, as the signal would run it here
            except SystemExit as exc:
                raise ImportError("initialization failed") from exc

    monkeypatch.delitem(sys.modules, "running_load.pipeline.config")
    monkeypatch.setattr(sys, "meta_path", [_SigtermWhileImporting(), *sys.meta_path])
    monkeypatch.setattr(rb, "_terminated", [])
    with pytest.raises(SystemExit) as exc:
        rb.main([str(tmp_path / "bag"), "-o", str(tmp_path / "out")])
    assert exc.value.code == 128 + signal.SIGTERM
    assert not (tmp_path / "out").exists()
