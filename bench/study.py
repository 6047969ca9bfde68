"""Benchmark of studies: the cost of one case, single-threaded, and a study on 1 and 2 workers.

Part 1, in this process with BLAS limited to one thread (``threadpoolctl``): on ``table6``
(30 s at 200 Hz, gravity, heave), the median wall time (``time.perf_counter``) and the median
CPU time (``time.process_time``, less sensitive to other processes on a shared machine) of
``--runs`` runs of each stage: ``simulate`` (the exact record), ``apply_measurement_noise``
(noise ``high``), ``reconstruct`` (inverse-variance weights), the identification of
``lvi-bias`` (equilibrium preload) on the reconstructed and on the direct motion, and one
whole noisy case (:func:`pilotdyn.studies.study.run_case` of an ID+KIN row, nothing cached).

Part 1 also times the cases of one grid point run together as one task does
(:func:`pilotdyn.studies.study.run_cases`: one simulation for all of them), per case.

Part 2: a study of ``--cases`` cases (``table6``; grid ``noise.level`` low/high x
``subject.height`` 1.6..2.0 m x ``motion`` direct/kinematic; seeds to make up the count; 30 s
records) run by ``pilotdyn study`` in a fresh process with each of ``--workers`` (default
``1,2``; a Dask ``LocalCluster``, one thread per worker, the command's wall time including the
cluster's start); the speed-up is the ratio of the 1- and 2-worker wall times. The CPU per case
is the sum of the rows' ``cpu_time`` over the cases. The load average is printed before and after
each run: on a machine shared with other work the figures are upper bounds.

``--write`` rewrites the section of ``docs/performance.md`` headed below (other sections are
kept); with ``--no-study`` the section's part 2 as the page has it is kept, with the date it was
measured on. A script, not a test: it asserts nothing about speed.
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

SECTION = "## Studies: the cost of one case, and a study on 1 and 2 workers (bench/study.py)"
HEIGHTS = [1.6, 1.7, 1.8, 1.9, 2.0]
POINT_SEEDS = 10


def _load() -> str:
    a = os.getloadavg()
    return f"{a[0]:.2f} / {a[1]:.2f} / {a[2]:.2f}"


def _timed(fn, runs):
    wall, cpu, out = [], [], None
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu), out


def one_case(runs: int) -> dict:
    import numpy as np
    from threadpoolctl import threadpool_limits

    from pilotdyn.estimation.direct import direct_motion
    from pilotdyn.estimation.identification import identify_equilibrium_preload
    from pilotdyn.estimation.reconstruction import reconstruct
    from pilotdyn.io.scenario import load_preset
    from pilotdyn.simulation.experiment import simulate
    from pilotdyn.simulation.measurement import apply_measurement_noise
    from pilotdyn.studies import study as st
    from pilotdyn.studies.noise_study import noise_weights

    with threadpool_limits(1):
        sc = load_preset("table6")
        mech = sc.model.build_mechanism()
        t = sc.test
        sim = lambda: simulate(mech, t.law, t.excitation, sc.model.mounts, duration=t.duration,  # noqa: E731
                               sample_rate=t.sample_rate, substeps=t.substeps, gravity=t.gravity,
                               progress=False)
        sim()  # warm-up
        w, c, exp = _timed(sim, runs)
        rows, cpu = {"simulate (30 s)": w}, {"simulate (30 s)": c}
        g = exp.gravity
        w, c, noisy = _timed(lambda: apply_measurement_noise(exp, "high", 1), runs)
        rows["noise (high, every channel)"], cpu["noise (high, every channel)"] = w, c
        weights = noise_weights(noisy, "high")
        w, c, kin = _timed(lambda: reconstruct(mech, noisy, weights=weights, gravity=g, progress=False), runs)
        rows["reconstruct (30 s, noisy)"], cpu["reconstruct (30 s, noisy)"] = w, c
        w, c, _ = _timed(lambda: identify_equilibrium_preload(mech, kin, "lvi-bias", g), runs)
        rows["identify ID+KIN"], cpu["identify ID+KIN"] = w, c
        w, c, _ = _timed(lambda: identify_equilibrium_preload(mech, direct_motion(mech, noisy), "lvi-bias", g), runs)
        rows["direct motion + identify (ID)"], cpu["direct motion + identify (ID)"] = w, c
        exact_rec = reconstruct(mech, exp, gravity=g, progress=False)
        rec_err = float(np.max(np.abs(exact_rec.q - exp.truth.q)))
        study = st.parse_study('base = "table6"\nlaw = "lvi-bias"\nseeds = 1\n[set]\n"noise.level" = "high"\n',
                               "bench.toml")
        row = st.study_cases(study)[0]

        def case():
            st._CACHE.clear()  # nothing reused: the cost of a case alone
            out = st.run_case(row)
            assert out["status"] == "ok", out["reason"]
            return out

        w, c, _ = _timed(case, runs)
        rows["one noisy case, ID+KIN (run_case, nothing cached)"] = w
        cpu["one noisy case, ID+KIN (run_case, nothing cached)"] = c
        label = "the same case less the simulation (its median less simulate's)"
        rows[label], cpu[label] = w - rows["simulate (30 s)"], c - cpu["simulate (30 s)"]
        # the cases of one grid point of the study below, as a task runs them: simulated once
        text, _ = study_file(POINT_SEEDS * 20)
        point = [r for r in st.study_cases(st.parse_study(text, "bench.toml"))
                 if r["values"]["subject.height"] == HEIGHTS[0]]

        # (a tree older than run_cases, to compare: the rows one after the other)
        run_cases = getattr(st, "run_cases", None) or (lambda rows: [st.run_case(r) for r in rows])

        def task():
            st._CACHE.clear()
            out = run_cases(point)
            assert all(o["status"] == "ok" for o in out), [o["reason"] for o in out if o["status"] != "ok"]
            return out

        w, c, _ = _timed(task, max(1, runs // 2))
        label = (f"per case of one grid point run together (run_cases: {len(point)} cases, {POINT_SEEDS} seeds x "
                 "2 noise levels x ID/ID+KIN, one simulation)")
        rows[label], cpu[label] = w / len(point), c / len(point)
    return {"wall": rows, "cpu": cpu, "closure": exp.truth.closure_violation, "reconstruction_error": rec_err}


def study_file(cases: int) -> tuple[str, int]:
    per_seed = 2 * len(HEIGHTS) * 2
    seeds = max(1, round(cases / per_seed))
    text = f"""name = "bench"
base = "table6"
law = "lvi-bias"
seeds = {seeds}
motion = ["direct", "kinematic"]
[grid]
"noise.level" = ["low", "high"]
"subject.height" = {HEIGHTS}
"""
    return text, seeds * per_seed


def run_study(text: str, workers: int, folder: Path) -> dict:
    study = folder / f"study-{workers}.toml"
    study.write_text(text)
    out = folder / f"results-{workers}.parquet"
    env = dict(os.environ, PYTHONPATH=str(HERE.parent / "src"), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    cmd = [sys.executable, "-c", "import sys; from pilotdyn.cli import main; sys.exit(main(sys.argv[1:]))",
           "study", str(study), "-o", str(out), "--workers", str(workers)]
    before = _load()
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    import pandas as pd

    df = pd.read_parquet(out)
    return {"workers": workers, "wall": wall, "cases": len(df), "ok": int((df["status"] == "ok").sum()),
            "case_median": float(df["wall_time"].median()), "cpu_per_case": float(df["cpu_time"].sum()) / len(df),
            "load_before": before, "load_after": _load()}


def kept_study_part(doc: Path = DOC) -> list[str]:
    """Part 2 of this section as the page has it (``--no-study --write`` keeps it): its lines from
    ``Part 2:`` to the machine, headed by the date of the run that measured them; empty when
    the page has none."""
    if not doc.exists():
        return []
    lines = doc.read_text(encoding="utf-8").splitlines()
    try:
        start = lines.index(SECTION)
    except ValueError:
        return []
    end = next((j for j in range(start + 1, len(lines)) if lines[j].startswith("## ")), len(lines))
    body = lines[start + 1:end]
    first = next((i for i, ln in enumerate(body) if ln.startswith("Part 2:")), None)
    if first is None:
        return []
    last = next((i for i in range(first, len(body)) if body[i] == "Machine:"), len(body))
    date = next((ln[len("- date: "):] for ln in body if ln.startswith("- date: ")), "an earlier run")
    part = body[first:last]
    while part and not part[-1].strip():
        part.pop()
    return [f"Part 2 is not rerun here (`--no-study`): as measured on {date}, with the tree of that date.", ""] + part + [""]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="runs of each stage (median)")
    ap.add_argument("--cases", type=int, default=1000, help="cases of the study (default 1000)")
    ap.add_argument("--workers", default="1,2",
                    help="worker counts to run the study with, comma-separated (default 1,2: the scaling)")
    ap.add_argument("--no-stages", action="store_true", help="skip part 1 (the stages of one case)")
    ap.add_argument("--no-study", action="store_true",
                    help="skip part 2 (the study on the workers); with --write the page's part 2 is kept, dated")
    ap.add_argument("--write", action="store_true", help=f"rewrite '{SECTION}' in {DOC}")
    args = ap.parse_args(argv)
    try:
        worker_counts = [int(w) for w in args.workers.split(",")]
    except ValueError:
        ap.error(f"--workers must be comma-separated integers, got {args.workers!r}")
    if not worker_counts or min(worker_counts) < 1:
        ap.error("--workers must list positive integers")
    load0 = _load()
    one = None if args.no_stages else one_case(args.runs)
    text, n = study_file(args.cases)
    runs = []
    if not args.no_study:
        with tempfile.TemporaryDirectory() as tmp:
            runs = [run_study(text, w, Path(tmp)) for w in worker_counts]
    lines = [SECTION, ""]
    if one is not None:
        lines += [f"Part 1: one case, single-threaded (BLAS limited to 1 thread), `table6` (30 s at 200 Hz), median "
                  f"of {args.runs} runs in one process; load average (1/5/15 min) before: {load0}.", "",
                  "| stage | wall (s) | CPU (s) |", "|---|---|---|"]
        lines += [f"| {k} | {one['wall'][k]:.3f} | {one['cpu'][k]:.3f} |" for k in one["wall"]]
        lines += ["", f"Closure violation of the simulated truth: {max(one['closure']):.1e}; noise-free "
                  f"reconstruction against the truth: {one['reconstruction_error']:.1e} rad.", ""]
    if not runs and args.no_study and args.write:
        lines += kept_study_part()
    if runs:
        lines += [f"Part 2: a study of {n} cases (`table6`, 30 s records; grid noise.level low/high x subject.height "
              f"{HEIGHTS[0]}..{HEIGHTS[-1]} m x motion direct/kinematic, {n // 20} seeds: {len(HEIGHTS)} exact "
              "simulations), `pilotdyn study --workers N` in a fresh process (cluster start included); CPU per "
              "case is the sum of the cases' `cpu_time` (CPU of the thread that ran each) over the cases:", "",
              "| workers | wall time (s) | cases ok | CPU per case (s) | median case wall (s, on its worker) | "
              "load before | load after |", "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['workers']} | {r['wall']:.1f} | {r['ok']} of {r['cases']} | {r['cpu_per_case']:.3f} | "
              f"{r['case_median']:.3f} | {r['load_before']} | {r['load_after']} |" for r in runs]
    by = {r["workers"]: r for r in runs}
    lines += [""]
    if 1 in by and 2 in by:
        lines += [f"Speed-up from 1 to 2 workers (wall): **{by[1]['wall'] / by[2]['wall']:.2f}x**."]
    for r in runs:
        lines += [f"{r['workers']} worker(s): 1000 cases at this rate: about {r['wall'] * 1000 / n:.0f} s."]
    cores = len(os.sched_getaffinity(0))
    # the 1-minute average: the 5- and 15-minute ones still remember work that ended before the runs
    if float(load0.split(" / ")[0]) > 0.5 * cores:
        lines += ["", f"The 1-minute load average before the runs ({load0}) was above half the {cores} cores: other work "
                  "shared the machine, so the wall times and the speed-up are not the machine's."]
    lines += machine_lines(machine(), "bench/study.py", "; `--cases 1000 --workers 1,2` by default")
    text_md = "\n".join(lines)
    publish(text_md, SECTION, args.write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
