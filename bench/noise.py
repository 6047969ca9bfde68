"""Benchmark of the noisy study (paper Tables 14/16): one noisy identification and the 20-seed cases.

Times (wall clock) one noise draw of ``table6`` identified by both routes (ID: direct motion;
ID+KIN: kinematic reconstruction) in this process, median of ``--runs``, and each whole case
(``table14``, ``table16``: one simulation, then ``--seeds`` draws in parallel on the machine's
cores). Prints markdown, with the figures of each case; ``--write`` rewrites the section of
``docs/performance.md`` headed below (other sections are kept).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))
sys.path.insert(0, str(HERE))

from performance_doc import DOC, machine, machine_lines, publish  # noqa: E402

from pilotdyn.io.scenario import load_preset  # noqa: E402
from pilotdyn.simulation.run import run_scenario  # noqa: E402
from pilotdyn.studies.noise_study import (
    NOISE_CASES,
    format_noise_table,
    identify_noisy,
    run_noise_case,  # noqa: E402
)

SECTION = "## Noisy study (bench/noise.py)"


def one_identification(runs: int) -> tuple[float, list]:
    s = load_preset("table6")
    mech = s.model.build_mechanism()
    exp = run_scenario(s, progress=False)
    times = []
    for seed in range(runs):
        t0 = time.perf_counter()
        identify_noisy(mech, exp, "high", seed)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="timed single identifications (median)")
    ap.add_argument("--seeds", type=int, default=20, help="noise seeds per case (default 20)")
    ap.add_argument("--write", action="store_true", help=f"rewrite '{SECTION}' in {DOC}")
    args = ap.parse_args(argv)
    t_one, runs = one_identification(args.runs)
    cases = []
    for name in NOISE_CASES:
        t0 = time.perf_counter()
        result = run_noise_case(name, seeds=args.seeds, progress=False)
        cases.append((name, time.perf_counter() - t0, result))
    info = machine()
    lines = [SECTION, "",
             "One noise draw of `table6` (30 s at 200 Hz, noise `high`), noisy channels then ID "
             "(direct motion) and ID+KIN (kinematic reconstruction), both identified (`lvi-bias`, "
             "equilibrium preload), in this process:", "",
             f"- median of {len(runs)}: **{t_one:.2f} s** (runs: {', '.join(f'{t:.2f}' for t in runs)})", "",
             f"Each case, {args.seeds} seeds in parallel on {os.cpu_count()} cores "
             "(`ProcessPoolExecutor`; the exact experiment simulated once):", "",
             "| case | wall time (s) | largest mean error ID (%) | largest mean error ID+KIN (%) | "
             "largest mean error ID+KIN+RI (%) |",
             "|---|---|---|---|---|"]
    lines += [f"| {n} | {t:.1f} | {r.largest_error('ID'):.3g} | {r.largest_error('ID+KIN'):.3g} | "
              + (f"{r.largest_error('ID+KIN+RI'):.3g} |" if "ID+KIN+RI" in r.routes else "– |")
              for n, t, r in cases]
    lines += machine_lines(info, "bench/noise.py", "; the full tables are in `docs/noise-study.md`")
    text = "\n".join(lines)
    publish(text, SECTION, args.write)
    for _, _, r in cases:
        print("```\n" + format_noise_table(r) + "\n```\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
