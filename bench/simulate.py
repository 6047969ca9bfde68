"""Benchmark of the virtual experiment, :func:`pilotdyn.experiment.simulate`.

Times the ``table6`` preset (30 s of motion, 200 Hz output, the preset's RK4 substeps --
automatic when the preset leaves them out, then chosen inside ``simulate`` and timed with it --
gravity on, heave only) as the median CPU time (``time.process_time``, the figure to compare on
a shared machine) and wall time (``time.perf_counter``) of several runs.
The mechanism is built once, outside the timed region; each timed run is one complete call
of ``simulate`` (seat motion, integration with closure projection, IMU channels). Prints a
markdown block with the figures, the closure violation reported by the truth, and the machine.

Usage::

    python bench/simulate.py                 # print the markdown block
    python bench/simulate.py --write         # also rewrite its section of docs/performance.md
    python bench/simulate.py --runs 9 --preset table9

This is a script, not a test: it asserts nothing about speed.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

# first: it puts this checkout's src/ on the path (benchmark it, whatever pilotdyn is installed)
from performance_doc import DOC, load_average, machine, machine_lines, publish

from pilotdyn.io.scenario import load_preset  # noqa: E402
from pilotdyn.model.dynamics import gravity_on  # noqa: E402
from pilotdyn.simulation.experiment import simulate, stable_substeps  # noqa: E402

SECTION = "## Virtual experiment (bench/simulate.py)"


def run(preset: str, runs: int, warmup: int) -> dict:
    sc = load_preset(preset)
    t0 = time.perf_counter()
    mech = sc.model.build_mechanism()
    test = sc.test
    t_build = time.perf_counter() - t0

    def once():
        t, c = time.perf_counter(), time.process_time()
        exp = simulate(mech, test.law, test.excitation, sc.model.mounts, duration=test.duration,
                       sample_rate=test.sample_rate, substeps=test.substeps, gravity=test.gravity,
                       progress=False, scenario_text=sc.text)
        return time.perf_counter() - t, time.process_time() - c, exp

    for _ in range(warmup):
        once()
    times, cpus, exp = [], [], None
    for _ in range(runs):
        dt, dc, exp = once()
        times.append(dt)
        cpus.append(dc)
    n_samples = int(round(test.duration * test.sample_rate))
    # the preset may leave the substeps to simulate() (automatic, from the fastest pole)
    substeps = test.substeps if test.substeps is not None else stable_substeps(
        mech, test.law, test.gravity, test.sample_rate)
    n_steps = n_samples * substeps
    return {"preset": preset, "scenario": sc, "build": t_build, "times": times, "cpus": cpus,
            "median": statistics.median(times), "cpu_median": statistics.median(cpus), "n_samples": n_samples, "n_steps": n_steps,
            "substeps": substeps,
            "n_evals": 4 * n_steps + 1, "closure": exp.truth.closure_violation}


def markdown(res: dict, info: dict) -> str:
    sc = res["scenario"]
    med = res["median"]
    ts = ", ".join(f"{t:.3f}" for t in res["times"])
    lines = [
        SECTION,
        "",
        f"Preset `{res['preset']}`: {sc.test.duration:g} s of motion, {sc.test.sample_rate:g} Hz output, "
        f"{res['substeps']} RK4 substeps per sample"
        f"{' (automatic)' if sc.test.substeps is None else ''} "
        f"(h = {1e3 / (sc.test.sample_rate * res['substeps']):g} ms), "
        f"gravity {'on' if gravity_on(sc.test.gravity) else 'off'}, axes `{sc.test.excitation.axes}`. "
        f"{res['n_steps']} RK4 steps, {res['n_evals']} `constraintDynamics` evaluations. "
        "The mechanism is built outside the timed region; a timed run is one whole "
        "`simulate()` call (seat motion, integration and closure projection, IMU channels).",
        "",
        "| quantity | value |",
        "|---|---|",
        f"| `simulate()` CPU time (`time.process_time`, single thread), median of {len(res['cpus'])} | "
        f"**{res['cpu_median']:.3f} s** |",
        f"| `simulate()` wall time, median of {len(res['times'])} | {med:.3f} s |",
        f"| fastest run | {min(res['times']):.3f} s |",
        f"| runs, wall (s) | {ts} |",
        f"| runs, CPU (s) | {', '.join(f'{c:.3f}' for c in res['cpus'])} |",
        f"| real-time factor (motion / wall) | {sc.test.duration / med:.1f} |",
        f"| per RK4 step | {1e6 * med / res['n_steps']:.1f} µs |",
        f"| per dynamics evaluation (whole run / evaluations) | {1e6 * med / res['n_evals']:.2f} µs |",
        f"| `build_mechanism()` (once) | {1e3 * res['build']:.1f} ms |",
        f"| closure violation (truth), translation | {res['closure'][0]:.2e} m |",
        f"| closure violation (truth), rotation | {res['closure'][1]:.2e} rad |",
    ]
    lines += machine_lines(info, "bench/simulate.py")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="table6", help="built-in scenario (default table6)")
    ap.add_argument("--runs", type=int, default=5, help="timed runs; the median is reported (default 5)")
    ap.add_argument("--warmup", type=int, default=0, help="untimed runs first (default 0)")
    ap.add_argument("--write", action="store_true",
                    help=f"rewrite the section '{SECTION[3:]}' of docs/performance.md")
    ap.add_argument("--doc", type=Path, default=DOC, help="document to update with --write")
    args = ap.parse_args(argv)
    if args.runs < 1:
        ap.error("--runs must be at least 1")
    load = load_average()  # other work on the machine inflates the figures: say how much
    res = run(args.preset, args.runs, args.warmup)
    info = machine()
    info["load average before the runs"] = load
    block = markdown(res, info)
    publish(block, SECTION, args.write, args.doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
