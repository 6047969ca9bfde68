"""Benchmark of the virtual experiment, :func:`pilotdyn.experiment.simulate`.

Times the ``table6`` preset (30 s of motion, 200 Hz output, the preset's RK4 substeps --
automatic when the preset leaves them out, then chosen inside ``simulate`` and timed with it --
gravity on, heave only) as the median CPU time (``time.process_time``, the figure to compare on
a shared machine) and wall time (``time.perf_counter``) of several runs, by each engine of
``simulate``: ``compiled`` (the numba kernels of ``pilotdyn.model.compiled``, what ``auto``
takes for this preset) and ``pinocchio`` (one ``constraintDynamics`` call per evaluation from
Python). The mechanism is built once, outside the timed region; each timed run is one complete
call of ``simulate`` (seat motion, integration with closure projection, IMU channels), after one
untimed call (by default) that loads the compiled kernels. The first call's cost in a fresh
process (``--jit``) is measured in two subprocesses sharing an empty ``NUMBA_CACHE_DIR``: cold
(numba compiles and writes the cache) then warm (it loads the cache). Prints a markdown block
with the figures, the closure violation reported by the truth, the largest difference of the
coordinates between the engines, and the machine.

Usage::

    python bench/simulate.py                 # print the markdown block
    python bench/simulate.py --write         # also rewrite its section of docs/performance.md
    python bench/simulate.py --runs 9 --preset table9 --engines compiled
    python bench/simulate.py --jit --parts     # first-call cost, stages one by one

This is a script, not a test: it asserts nothing about speed.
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

import numpy as np

# first: it puts this checkout's src/ on the path (benchmark it, whatever pilotdyn is installed)
from performance_doc import DOC, load_average, machine, machine_lines, publish

from pilotdyn.io.scenario import load_preset  # noqa: E402
from pilotdyn.model.dynamics import gravity_on  # noqa: E402
from pilotdyn.simulation.experiment import simulate, stable_substeps  # noqa: E402

SECTION = "## Virtual experiment (bench/simulate.py)"


ENGINES = ("compiled", "pinocchio")

#: A fresh process: the import, then the first and the second simulate() of 1 s of table6.
FIRST_CALL = """
import sys, time
sys.path.insert(0, {src!r})
t0, c0 = time.perf_counter(), time.process_time()
from pilotdyn.io.scenario import load_preset
from pilotdyn.simulation.experiment import simulate
sc = load_preset("table6").with_test(duration=1.0)
mech, t = sc.model.build_mechanism(), sc.test
t1, c1 = time.perf_counter(), time.process_time()
once = lambda: simulate(mech, t.law, t.excitation, sc.model.mounts, duration=t.duration,
                        sample_rate=t.sample_rate, gravity=t.gravity, progress=False)
once()
t2, c2 = time.perf_counter(), time.process_time()
once()
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2, c1 - c0, c2 - c1)
"""


def first_calls() -> list[tuple[float, ...]]:
    """(import, first call, second call) wall times and (import, first call) CPU times (s) of two
    fresh processes on one empty numba cache directory: cold, then warm."""
    src = str(Path(__file__).resolve().parent.parent / "src")
    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for _ in range(2):
            res = subprocess.run([sys.executable, "-c", FIRST_CALL.format(src=src)], env=env,
                                 capture_output=True, text=True, check=True)
            out.append(tuple(float(x) for x in res.stdout.split()))
    return out


def parts(preset: str, runs: int) -> dict:
    """CPU time (s, median of ``runs``) of each stage of ``simulate()`` with the compiled engine,
    called one by one as ``simulate`` calls them, and of one ``pin.constraintDynamics`` call."""
    import pinocchio as pin

    from pilotdyn.model import compiled
    from pilotdyn.model.dynamics import imposed_law
    from pilotdyn.model.sensors import add_imu_frames, imu_channels
    from pilotdyn.simulation.excitation import seat_motion

    sc = load_preset(preset)
    mech, t = sc.model.build_mechanism(), sc.test
    g = np.asarray(t.gravity, dtype=float)
    n = int(round(t.duration * t.sample_rate))
    out, keep = {}, {}

    def timed(name, fn):
        fn()
        cpus = []
        for _ in range(runs):
            c = time.process_time()
            keep[name] = fn()
            cpus.append(time.process_time() - c)
        out[name] = statistics.median(cpus)

    timed("preload (imposed_law)", lambda: imposed_law(mech, t.law, g))
    law = keep["preload (imposed_law)"]
    timed("step choice (stable_substeps)", lambda: stable_substeps(mech, law, g, t.sample_rate))
    sub = keep["step choice (stable_substeps)"]
    h = 1.0 / (t.sample_rate * sub)
    timed("seat motion", lambda: seat_motion(t.excitation, n / t.sample_rate, h / 2))
    seat = keep["seat motion"]
    timed("arrays of the model (compiled_model)", lambda: compiled.compiled_model(mech))
    cm = keep["arrays of the model (compiled_model)"]
    rows = np.subtract(g, seat.acceleration)
    timed("integration (compiled.integrate: RK4, restore, checks)",
          lambda: compiled.integrate(cm, law, mech.q0(), rows, n, sub, h, t.sample_rate))
    qva = keep["integration (compiled.integrate: RK4, restore, checks)"][0]
    Q, V, A = (np.ascontiguousarray(qva[:, i * mech.nq:(i + 1) * mech.nq]) for i in range(3))
    idx = np.arange(n + 1) * sub * 2
    fids = add_imu_frames(mech, sc.model.mounts)
    timed("IMU channels (sensors.imu_channels)",
          lambda: imu_channels(mech, fids, Q, V, A, seat.position[idx], seat.acceleration[idx], g))
    data, cmodels, cdatas = mech.new_workspace()
    prox = pin.ProximalSettings(1e-12, 1e-10, 3)
    calls = 2000
    zero = np.zeros(mech.nq)

    def pinocchio_calls():
        for _ in range(calls):
            pin.constraintDynamics(mech.model, data, Q[100], V[100], zero, cmodels, cdatas, prox)

    timed("pinocchio", pinocchio_calls)
    per_call = out.pop("pinocchio") / calls
    return {"parts": out, "constraint_dynamics": per_call, "n_evals": 4 * n * sub + 1}


def parts_lines(p: dict) -> list[str]:
    total = sum(p["parts"].values())
    lines = ["", "Stages of `simulate()` with the compiled engine, called one by one (`--parts`; CPU, "
             "median of the runs):", "", "| stage | CPU (ms) | share |", "|---|---|---|"]
    for name, c in p["parts"].items():
        lines.append(f"| {name} | {1e3 * c:.1f} | {100 * c / total:.0f} % |")
    lines += ["", f"One `pin.constraintDynamics` call from Python (the `pinocchio` engine's evaluation, "
              f"mean of 2000 at one state): {1e6 * p['constraint_dynamics']:.1f} µs CPU; its "
              f"{p['n_evals']} evaluations alone: {p['n_evals'] * p['constraint_dynamics']:.3f} s."]
    return lines


def run(preset: str, runs: int, warmup: int, engines=ENGINES) -> dict:
    sc = load_preset(preset)
    t0 = time.perf_counter()
    mech = sc.model.build_mechanism()
    test = sc.test
    t_build = time.perf_counter() - t0

    def once(engine):
        t, c = time.perf_counter(), time.process_time()
        exp = simulate(mech, test.law, test.excitation, sc.model.mounts, duration=test.duration,
                       sample_rate=test.sample_rate, substeps=test.substeps, gravity=test.gravity,
                       progress=False, scenario_text=sc.text, engine=engine)
        return time.perf_counter() - t, time.process_time() - c, exp

    per_engine = {}
    for engine in engines:
        for _ in range(warmup):
            once(engine)
        times, cpus, exp = [], [], None
        for _ in range(runs):
            dt, dc, exp = once(engine)
            times.append(dt)
            cpus.append(dc)
        per_engine[engine] = {"times": times, "cpus": cpus, "median": statistics.median(times),
                              "cpu_median": statistics.median(cpus), "closure": exp.truth.closure_violation,
                              "q": exp.truth.q}
    n_samples = int(round(test.duration * test.sample_rate))
    # the preset may leave the substeps to simulate() (automatic, from the fastest pole)
    substeps = test.substeps if test.substeps is not None else stable_substeps(
        mech, test.law, test.gravity, test.sample_rate)
    n_steps = n_samples * substeps
    diff = None
    if len(per_engine) == 2:
        diff = float(np.abs(per_engine["compiled"]["q"] - per_engine["pinocchio"]["q"]).max())
    return {"preset": preset, "scenario": sc, "build": t_build, "engines": per_engine,
            "n_samples": n_samples, "n_steps": n_steps, "substeps": substeps,
            "n_evals": 4 * n_steps + 1, "q_difference": diff, "warmup": warmup}


def markdown(res: dict, info: dict, jit=None, stage_parts=None) -> str:
    sc = res["scenario"]
    engines = list(res["engines"])
    lines = [
        SECTION,
        "",
        f"Preset `{res['preset']}`: {sc.test.duration:g} s of motion, {sc.test.sample_rate:g} Hz output, "
        f"{res['substeps']} RK4 substeps per sample"
        f"{' (automatic)' if sc.test.substeps is None else ''} "
        f"(h = {1e3 / (sc.test.sample_rate * res['substeps']):g} ms), "
        f"gravity {'on' if gravity_on(sc.test.gravity) else 'off'}, axes `{sc.test.excitation.axes}`. "
        f"{res['n_steps']} RK4 steps, {res['n_evals']} evaluations of the constrained dynamics. "
        "The mechanism is built outside the timed region; a timed run is one whole "
        "`simulate()` call (seat motion, integration and closure projection, IMU channels), "
        f"after {res['warmup']} untimed call(s) per engine; `compiled` is what `engine='auto'` "
        "takes here, `pinocchio` one `constraintDynamics` call per evaluation from Python.",
        "",
        "| quantity | " + " | ".join(f"`{e}`" for e in engines) + " |",
        "|---|" + "---|" * len(engines),
    ]
    E = res["engines"]

    def row(name, fmt):
        return f"| {name} | " + " | ".join(fmt(E[e]) for e in engines) + " |"

    n = len(E[engines[0]]["cpus"])
    lines += [
        row(f"`simulate()` CPU time (`time.process_time`, single thread), median of {n}",
            lambda r: f"**{r['cpu_median']:.3f} s**"),
        row(f"`simulate()` wall time, median of {n}", lambda r: f"{r['median']:.3f} s"),
        row("runs, CPU (s)", lambda r: ", ".join(f"{c:.3f}" for c in r["cpus"])),
        row("runs, wall (s)", lambda r: ", ".join(f"{t:.3f}" for t in r["times"])),
        row("real-time factor (motion / CPU)", lambda r: f"{sc.test.duration / r['cpu_median']:.0f}"),
        row("per RK4 step (CPU)", lambda r: f"{1e6 * r['cpu_median'] / res['n_steps']:.1f} µs"),
        row("per dynamics evaluation (whole run's CPU / evaluations)",
            lambda r: f"{1e6 * r['cpu_median'] / res['n_evals']:.2f} µs"),
        row("closure violation (truth), translation", lambda r: f"{r['closure'][0]:.2e} m"),
        row("closure violation (truth), rotation", lambda r: f"{r['closure'][1]:.2e} rad"),
    ]
    lines += ["", f"`build_mechanism()` (once): {1e3 * res['build']:.1f} ms."]
    if res["q_difference"] is not None:
        lines.append(f"Largest difference of the coordinates between the engines: "
                     f"{res['q_difference']:.1e} rad.")
    if jit is not None:
        (ci, cf, cs, cci, ccf), (wi, wf, ws, wci, wcf) = jit
        lines.append(
            "First call in a fresh process (1 s of `table6`; `--jit`), CPU (wall): with an empty "
            f"numba cache {ccf:.2f} s ({cf:.2f} s; numba compiles and writes the cache; the second "
            f"call {1e3 * cs:.0f} ms wall), with the cache written by that run {wcf:.2f} s "
            f"({wf:.2f} s; numba's import and the cache's load; the second call {1e3 * ws:.0f} ms); "
            f"the imports before it {cci:.2f} s and {wci:.2f} s ({ci:.2f} s and {wi:.2f} s).")
    if stage_parts is not None:
        lines += parts_lines(stage_parts)
    lines += machine_lines(info, "bench/simulate.py")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="table6", help="built-in scenario (default table6)")
    ap.add_argument("--runs", type=int, default=5, help="timed runs per engine; the median is reported (default 5)")
    ap.add_argument("--warmup", type=int, default=1,
                    help="untimed runs first, per engine (default 1: the compiled kernels loaded)")
    ap.add_argument("--engines", default=",".join(ENGINES),
                    help="comma-separated engines of simulate() to time (default compiled,pinocchio)")
    ap.add_argument("--jit", action="store_true",
                    help="also measure the first call in fresh processes, numba cache cold and warm")
    ap.add_argument("--parts", action="store_true",
                    help="also time the stages of simulate() one by one, and one constraintDynamics call")
    ap.add_argument("--write", action="store_true",
                    help=f"rewrite the section '{SECTION[3:]}' of docs/performance.md")
    ap.add_argument("--doc", type=Path, default=DOC, help="document to update with --write")
    args = ap.parse_args(argv)
    if args.runs < 1:
        ap.error("--runs must be at least 1")
    engines = tuple(e.strip() for e in args.engines.split(",") if e.strip())
    if not engines or any(e not in ENGINES for e in engines):
        ap.error(f"--engines: choose among {', '.join(ENGINES)}")
    load = load_average()  # other work on the machine inflates the figures: say how much
    jit = first_calls() if args.jit else None
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        res = run(args.preset, args.runs, args.warmup, engines)
        stage_parts = parts(args.preset, args.runs) if args.parts else None
    info = machine()
    info["threads"] = "1 (BLAS and OpenMP limited by threadpoolctl; the numba kernels are serial)"
    info["load average before the runs"] = load
    info["load average after the runs"] = load_average()
    block = markdown(res, info, jit, stage_parts)
    publish(block, SECTION, args.write, args.doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
