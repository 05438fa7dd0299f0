"""Run code in a process where the compiled kernels are off (``RUNNING_LOAD_COMPILED=0``), as where numba is missing.

``in_plain_process(fn_name, *args)`` calls ``fn_name`` (a function of this module) in such a
process and returns its result (pickled both ways).
"""

from __future__ import annotations

import math
import os
import pickle
import subprocess
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


def stance_keys(out: list) -> list[tuple]:
    """What a detected stance is: every stamp, sample, flag, foot and extra (NaN as text so that lists compare)."""
    rows = []
    for d in out:
        st = d.stance
        extra = tuple((k, "nan" if isinstance(v, float) and math.isnan(v) else v) for k, v in sorted(st.extra.items()))
        rows.append((
            st.touchdown_s, st.toeoff_s, d.declared_at_s, st.t_s.tobytes(), st.f_vertical_mps2.tobytes(), int(st.flags),
            st.step_time_s, st.impulse_period_s, d.index, "nan" if math.isnan(d.tilt_deg) else d.tilt_deg, d.foot.foot,
            d.foot.confidence, d.toeoff_cue, extra,
        ))  # fmt: skip
    return rows


def feed(det: Any, t: Any, acc: Any, q: Any = None, gyro: Any = None, chunk: int | None = None) -> list:
    """Feed a detector sample by sample (``chunk`` None, as the live node) or in chunks, then flush."""
    out = []
    if chunk is None:
        for k in range(len(t)):
            out += det.push(t[k], acc[k], None if q is None else tuple(q[k]), None if gyro is None else tuple(gyro[k]))
    else:
        for k in range(0, len(t), chunk):
            sl = slice(k, k + chunk)
            out += det.push_many(t[sl], acc[sl], None if q is None else q[sl], None if gyro is None else gyro[sl])
    return out + det.flush()


def detect(cases: list[tuple]) -> list[tuple[list[tuple], dict, str]]:
    """Each ``(t, acc, settings kwargs, q, gyro, chunk)`` through a new detector: its stances, counters and status."""
    from running_load.segmentation import DetectorSettings, StanceDetector

    out = []
    for t, acc, kwargs, q, gyro, chunk in cases:
        det = StanceDetector(DetectorSettings(**kwargs))
        stances = stance_keys(feed(det, t, acc, q, gyro, chunk))
        out.append((stances, det.counters.as_dict(), repr(det.status)))
    return out


def in_plain_process(fn_name: str, *args: Any) -> Any:
    """``fn_name(*args)`` of this module, run in a new process with ``RUNNING_LOAD_COMPILED=0``."""
    env = dict(os.environ, RUNNING_LOAD_COMPILED="0", PYTHONPATH=os.pathsep.join([str(HERE), str(HERE.parent)]))
    code = (
        "import pickle, sys, plain_path; fn, args = pickle.load(sys.stdin.buffer); "
        "sys.stdout.buffer.write(pickle.dumps(getattr(plain_path, fn)(*args)))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], input=pickle.dumps((fn_name, args)), capture_output=True, env=env, timeout=600
    )
    if proc.returncode:
        raise AssertionError(proc.stderr.decode(errors="replace")[-3000:])
    return pickle.loads(proc.stdout)
