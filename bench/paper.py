"""Benchmark of the main job: ``pilotdyn paper`` and each of its stages.

Times (wall clock, median of ``--runs``) the whole ``pilotdyn paper`` command in a fresh
process, and, in this process, each stage on the presets it uses: simulate (one 30 s
experiment), reconstruct (over-constrained inverse kinematics of its channels) and identify
(power balance and least squares). ``--write`` rewrites the section of
``docs/performance.md`` headed below; other sections are kept.

Targets (issue "Motion reconstruction and power-balance identification"): the whole of
``pilotdyn paper`` <= 60 s and the reconstruction of a 30 s record <= 1 s, on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))
sys.path.insert(0, str(HERE))

from performance_doc import DOC, machine, machine_lines, publish  # noqa: E402

from pilotdyn.estimation.identification import identify_power_balance  # noqa: E402
from pilotdyn.estimation.reconstruction import reconstruct  # noqa: E402
from pilotdyn.io.scenario import load_preset  # noqa: E402
from pilotdyn.simulation.run import run_scenario  # noqa: E402
from pilotdyn.studies.paper import CASES  # noqa: E402

SECTION = "## Main job and its stages (bench/paper.py)"


def _median_time(fn, runs):
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def stages(runs: int) -> list[tuple]:
    rows = []
    presets = {}
    for _, columns in CASES.values():
        for _, preset, law in columns:
            presets.setdefault(preset, []).append(law)
    for preset, laws in presets.items():
        s = load_preset(preset)
        mech = s.model.build_mechanism()
        t_sim, exp = _median_time(lambda: run_scenario(s, progress=False), runs)
        t_rec, motion = _median_time(lambda: reconstruct(mech, exp, gravity=exp.truth.gravity), runs)
        for law in laws:
            t_id, _ = _median_time(lambda: identify_power_balance(mech, motion, law, exp.truth.gravity), runs)
            rows.append((preset, law, t_sim, t_rec, t_id))
    return rows


def whole(runs: int) -> float:
    cmd = [sys.executable, "-c", "import sys; from pilotdyn.cli import main; sys.exit(main(['paper']))"]
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        env = dict(os.environ, PYTHONPATH=str(HERE.parent / "src"))
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=env)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def markdown(rows, total, total_runs, info) -> str:
    lines = [SECTION, "",
             "Each stage on the 30 s presets of `pilotdyn paper` (median of the runs, in this process); "
             "the whole command in a fresh process (imports included).", "",
             "| preset | law | simulate (s) | reconstruct (s) | identify (s) |", "|---|---|---|---|---|"]
    lines += [f"| {p} | {law} | {a:.2f} | {b:.2f} | {c:.3f} |" for p, law, a, b, c in rows]
    lines += ["", f"`pilotdyn paper` (all cases), median of {len(total_runs)}: **{total:.1f} s** "
              f"(runs: {', '.join(f'{t:.1f}' for t in total_runs)}; target 60 s). "
              f"Reconstruction of a 30 s record: at most **{max(r[3] for r in rows):.2f} s** (target 1 s)."]
    lines += machine_lines(info, "bench/paper.py")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="runs per figure (median)")
    ap.add_argument("--write", action="store_true", help=f"rewrite '{SECTION}' in {DOC}")
    args = ap.parse_args(argv)
    rows = stages(args.runs)
    total, total_runs = whole(args.runs)
    text = markdown(rows, total, total_runs, machine())
    publish(text, SECTION, args.write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
