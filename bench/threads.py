"""Thread count of the numerical kernels: ``identify`` on table9 and ``pilotdyn paper``.

Runs each command as a user would (a fresh ``pilotdyn`` process, wall clock) with
``--threads 1`` (the default since issue 16) and ``--threads N`` for N the machine's cores
(what OpenBLAS took by itself before), ``--runs`` times each, interleaved, and prints the
median. The environment's OMP/OPENBLAS/MKL thread variables are removed for the runs so
that only ``--threads`` sets the count. Prints markdown; ``--write`` rewrites the section of
``docs/performance.md`` headed below.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))
sys.path.insert(0, str(HERE))

from performance_doc import DOC, machine, machine_lines, publish  # noqa: E402

SECTION = "## Threads (bench/threads.py)"


def _env() -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "PILOTDYN_THREADS")}
    env["PYTHONPATH"] = str(HERE.parent / "src") + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _run(argv) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import sys; from pilotdyn.cli import main; sys.exit(main())", *argv],
                   check=True, stdout=subprocess.DEVNULL, env=_env())
    return time.perf_counter() - t0


def kernel_times(exp_path: str, counts, runs: int) -> dict:
    """In this process: the identification step alone (power balance and least squares of
    ``lvo`` on the table9 record's reconstructed motion) under ``threadpool_limits(n)``."""
    from threadpoolctl import threadpool_limits

    from pilotdyn.estimation.identification import identify_power_balance
    from pilotdyn.estimation.reconstruction import reconstruct
    from pilotdyn.io.hdf5 import read_experiment
    from pilotdyn.io.scenario import load_preset

    exp = read_experiment(exp_path)
    scenario = load_preset("table9")
    mech = scenario.model.build_mechanism()
    g = scenario.test.gravity
    motion = reconstruct(mech, exp, gravity=g, progress=False)
    out = {n: [] for n in counts}
    for _ in range(runs):
        for n in counts:
            with threadpool_limits(limits=n):
                t0 = time.perf_counter()
                identify_power_balance(mech, motion, "lvo", g)
                out[n].append(time.perf_counter() - t0)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="runs per command and thread count (median)")
    ap.add_argument("--paper-runs", type=int, default=3, help="runs of pilotdyn paper per thread count")
    ap.add_argument("--write", action="store_true", help=f"rewrite '{SECTION}' in {DOC}")
    args = ap.parse_args(argv)
    cores = os.cpu_count() or 1
    counts = (1, cores) if cores > 1 else (1, 2)
    with tempfile.TemporaryDirectory() as d:
        exp = os.path.join(d, "table9.h5")
        _run(["simulate", "--preset", "table9", "-o", exp])
        commands = {"identify table9 (lvo, 30 s)": (["identify", exp, "--law", "lvo", "-o",
                                                    os.path.join(d, "r.json")], args.runs),
                    "pilotdyn paper": (["paper"], args.paper_runs)}
        times = {name: {n: [] for n in counts} for name in commands}
        kernel = kernel_times(exp, counts, 2 * args.runs + 1)
        for name, (cmd, runs) in commands.items():
            for _ in range(runs):
                for n in counts:
                    times[name][n].append(_run(cmd + ["--threads", str(n)]))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [SECTION, "",
             f"Wall clock of a fresh `pilotdyn` process (imports included), median of the runs, the thread "
             f"counts interleaved; `--threads 1` is the default, `--threads {counts[1]}` what the BLAS took "
             f"by itself before (one per core). Load average at the end: {load:.1f} on {cores} cores (the "
             f"machine is shared).", "",
             "| command | threads | median (s) | runs (s) |", "|---|---|---|---|"]
    for n, ts in kernel.items():
        lines.append(f"| identification step alone, in process (table9, lvo) | {n}{' (default)' if n == 1 else ''} | "
                     f"{statistics.median(ts):.3f} | " + ", ".join(f"{t:.3f}" for t in ts) + " |")
    for name, per in times.items():
        for n, ts in per.items():
            lines.append(f"| {name} | {n}{' (default)' if n == 1 else ''} | {statistics.median(ts):.2f} | "
                         + ", ".join(f"{t:.2f}" for t in ts) + " |")
    info = machine()
    lines += machine_lines(info, "bench/threads.py")
    text = "\n".join(lines)
    publish(text, SECTION, args.write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
