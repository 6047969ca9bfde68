"""Issue 17: how the import's mounting estimates move with its clock offset. Re-imports the
measured sets bench/measured.py exported (DIR/seed*/metadata.toml) twice: with the clock offset
of the bias-compensated fit (the import as it is) and with the plain least-squares lag forced
back; prints the mean mounting error and the share of the 1.96-sigma intervals covering it.

    PYTHONPATH=src python3 bench/measured_clock_mounting.py /tmp/measured17
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

import pilotdyn.estimation.calibration as calibration
from pilotdyn.io.importer import import_with_report


def score(folder: Path):
    errs, covered = [], []
    for d in sorted(folder.glob("seed*")):
        _, rep = import_with_report(d / "metadata.toml")
        truth = json.loads((d / "truth.json").read_text())
        for name, s in truth["sensors"].items():
            a = rep.alignment[name]
            miss = np.degrees((Rotation.from_rotvec(np.radians(s["rotation_deg"])).inv()
                               * Rotation.from_rotvec(np.radians(a["rotation_deg"]))).magnitude())
            errs.append(miss)
            covered.append(miss <= 1.96 * a["uncertainty_deg"])
    return float(np.mean(errs)), float(np.mean(covered)), len(errs)


def main():
    folder = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/measured")
    m, c, n = score(folder)
    print("compensated clock offset: mean %.2f deg, 1.96 sigma covers %.0f %% of %d" % (m, 100 * c, n))
    original = calibration.estimate_clock_offset
    calibration.estimate_clock_offset = lambda *a, noise_mask=None, **k: original(*a, **k)
    try:
        m, c, n = score(folder)
    finally:
        calibration.estimate_clock_offset = original
    print("least-squares clock offset: mean %.2f deg, 1.96 sigma covers %.0f %% of %d" % (m, 100 * c, n))


if __name__ == "__main__":
    main()
