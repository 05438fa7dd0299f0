"""Reader of the Alcantara et al. (2022) sacral-accelerometer + treadmill recordings.

Alcantara RS, Edwards WB, Millet GY, Grabowski AM (2022). Predicting continuous ground reaction
forces from accelerometers during uphill and downhill running: a recurrent neural network
solution. PeerJ 10:e12752. doi:10.7717/peerj.12752. Data: Apache-2.0.

Layout: ``Accelerometer_one_sub.csv`` (trials x 4960: vertical then anterior-posterior, in g,
500 Hz), ``GRF_one_sub.csv`` (trials x 2480: treadmill normal force in body weights) and
``Sub_Info_one_sub.csv`` (one row per trial).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import DataFormatError
from running_load.signal.filters import FloatArray

RATE_HZ = 500.0


@dataclass(frozen=True)
class Trial:
    """One treadmill trial.

    Attributes:
        index: row in the files.
        t_s: sample stamps from the trial's start (s).
        vertical_mps2: sensor-frame vertical specific force (m/s^2; recorded in g, clipped at 0).
        ap_mps2: sensor-frame anterior-posterior specific force (m/s^2).
        force_n: treadmill normal force (N).
        body_mass_kg: the runner's mass.
        speed_mps: treadmill speed.
        slope_deg: treadmill slope (positive uphill).
    """

    index: int
    t_s: FloatArray
    vertical_mps2: FloatArray
    ap_mps2: FloatArray
    force_n: FloatArray
    body_mass_kg: float
    speed_mps: float
    slope_deg: float


def load_trials(folder: str | Path) -> list[Trial]:
    """Read every trial of the recording folder.

    Raises:
        DataFormatError: a file is missing or its shape disagrees with the documented layout.
    """
    root = Path(folder)
    try:
        acc = np.loadtxt(root / "Accelerometer_one_sub.csv", delimiter=",", ndmin=2)
        grf = np.loadtxt(root / "GRF_one_sub.csv", delimiter=",", ndmin=2)
        with open(root / "Sub_Info_one_sub.csv", newline="") as fh:
            info = list(csv.DictReader(fh))
    except (OSError, ValueError) as exc:
        raise DataFormatError(f"cannot read the Alcantara 2022 files in {root}: {exc}") from exc
    n = grf.shape[1]
    if acc.shape != (grf.shape[0], 2 * n) or len(info) != grf.shape[0]:
        raise DataFormatError(
            f"expected accelerometer ({grf.shape[0]}, {2 * n}) and {grf.shape[0]} info rows, "
            f"got {acc.shape} and {len(info)}"
        )
    t = np.arange(n) / RATE_HZ
    trials = []
    for i, row in enumerate(info):
        mass = float(row["Mass"])
        trials.append(
            Trial(
                index=i,
                t_s=t,
                vertical_mps2=acc[i, :n] * G,
                ap_mps2=acc[i, n:] * G,
                force_n=grf[i] * mass * G,
                body_mass_kg=mass,
                speed_mps=float(row["Speed"]),
                slope_deg=float(row["Slope"]),
            )
        )
    return trials
