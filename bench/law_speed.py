"""Cost of the nonlinear joint laws in the simulation and in compare-laws (docs/performance.md).

Times ``simulate()`` of the ``table6`` preset (30 s, 200 Hz, gravity, heave) with the study
law of each family (``pilotdyn.studies.law_choice.study_law``; the linear one is the preset's
own law), median of ``--runs``, and one ``compare_laws`` of a 10 s record on the four
isotropic families with preload, with and without the re-simulated cross-validation.

    python3 bench/law_speed.py --runs 5
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))
sys.path.insert(0, str(HERE))

from performance_doc import machine  # noqa: E402

from pilotdyn.io.scenario import load_preset  # noqa: E402
from pilotdyn.simulation.experiment import simulate, stable_substeps  # noqa: E402
from pilotdyn.studies.law_choice import STUDY_FAMILIES, run_law_choice, study_law  # noqa: E402


def time_simulate(family: str, runs: int):
    sc = load_preset("table6")
    mech = sc.model.build_mechanism()
    test = sc.test
    law = test.law if family == "lv" else study_law(family)
    times = []
    for _ in range(runs + 1):  # the first run warms up
        t = time.perf_counter()
        simulate(mech, law, test.excitation, sc.model.mounts, duration=test.duration,
                 sample_rate=test.sample_rate, substeps=test.substeps, gravity=test.gravity,
                 progress=False)
        times.append(time.perf_counter() - t)
    substeps = stable_substeps(mech, law, test.gravity, test.sample_rate)
    return statistics.median(times[1:]), substeps


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=5)
    a = ap.parse_args()
    print("| law (table6, 30 s) | RK4 substeps | `simulate()` median |")
    print("|---|---|---|")
    for family in STUDY_FAMILIES:
        med, sub = time_simulate(family, a.runs)
        name = "lvi (the preset)" if family == "lv" else study_law(family).kind
        print(f"| {name} | {sub} | {med:.3f} s |")
    for resim in (False, True):
        t = time.perf_counter()
        run_law_choice("cubic", "low", seed=1, duration=10.0, resimulate=resim)
        print(f"compare_laws, 10 s record, 4 candidates, 5 folds, re-simulation {'on' if resim else 'off'} "
              f"(simulation and reconstruction included): {time.perf_counter() - t:.1f} s")
    for k, v in machine().items():
        print(f"- {k}: {v}")


if __name__ == "__main__":
    main()
