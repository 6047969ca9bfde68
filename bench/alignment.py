"""Issue 17: calibration of the import's alignment estimates over many seeds (import only).

table6 exported as a measured set with `realistic` imperfections, seeds 0..N-1, then
`pilotdyn import`; each estimate scored against truth.json with its reported uncertainty:

* mounting rotation of each sensor: the error vector (rotation vector of R_true^-1 R_est,
  sensor axes, deg) per axis against 1.96 sigma_i (sigma_i^2 = the diagonal of the reported
  `covariance_deg2`) and jointly, the squared Mahalanobis distance with the full 3x3
  covariance against chi2.ppf(0.95, 3) = 7.81; the old test (the error's magnitude against
  1.96 x the largest principal sigma, `uncertainty_deg`) beside them;
* clock offset: |error| against 1.96 x its `stderr`;
* gyroscope biases: per axis against 1.96 x `gyro_bias_stderr`, the truth being the bias's
  mean over the static interval (what a mean at rest estimates) and, beside it, over the
  excitation (what the identification needs).

Mounting offsets are not estimated (the import keeps the metadata's), so not scored.

    PYTHONPATH=src python3 bench/alignment.py --seeds 30 -o /tmp/alignment

Reuses DIR/table6.h5 and DIR/seedN/ (export, import) when present; writes DIR/alignment.json
and DIR/alignment.md.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from measured import alignment_scores, alignment_summary
from pilotdyn.cli import main


def run(seeds, folder: Path, reimport: bool):
    folder.mkdir(parents=True, exist_ok=True)
    sim = folder / "table6.h5"
    if not sim.exists():
        main(["simulate", "--preset", "table6", "-o", str(sim)])
    records, cpu = [], []
    for seed in seeds:
        d = folder / f"seed{seed}"
        if not (d / "metadata.toml").exists():
            main(["export-measured", str(sim), "-o", str(d), "--seed", str(seed)])
        m, rep = d / "measured.h5", d / "import.json"
        if reimport or not rep.exists():
            for f in (m, rep):
                f.unlink(missing_ok=True)
            t0 = time.process_time()
            main(["import", str(d / "metadata.toml"), "-o", str(m), "--report", str(rep)])
            cpu.append(time.process_time() - t0)
        truth = json.loads((d / "truth.json").read_text())
        records.append({"seed": seed, **alignment_scores(truth, json.loads(rep.read_text()))})
    return records, cpu


def cli():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=30)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--reimport", action="store_true", help="import again even where DIR/seedN/import.json exists")
    p.add_argument("-o", "--output", default="/tmp/alignment")
    a = p.parse_args()
    folder = Path(a.output)
    records, cpu = run(list(range(a.first_seed, a.first_seed + a.seeds)), folder, a.reimport)
    (folder / "alignment.json").write_text(json.dumps(records, indent=1))
    text = alignment_summary(records)
    if cpu:
        text += f"\nimport CPU time (this process): median {np.median(cpu):.1f} s per set ({len(cpu)} imports).\n"
    (folder / "alignment.md").write_text(text)
    print(text)


if __name__ == "__main__":
    cli()
