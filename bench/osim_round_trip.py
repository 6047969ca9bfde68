"""OpenSim round trip: export, OpenSim's simulation against pilotdyn's, identification.

For ``table6`` (its mechanism and law, the equilibrium preload under OpenSim's customary
9.81 m/s^2) and each record length and OpenSim integrator accuracy asked:

1. export the arm-collective mechanism with the seat motion (:func:`write_arm_osim`);
2. simulate it in OpenSim (``Manager``, IMU components; :func:`simulate_arm_osim`) and in
   pilotdyn on the same prescribed seat motion (:func:`prescribed_seat_motion`);
3. compare: RMS of the difference over the RMS of pilotdyn's channel (collective angle; the
   largest over the IMU channels);
4. identify the OpenSim record with ``pilotdyn identify --law lvi-bias --model ARM.osim``
   (kinematic reconstruction, the .osim's mounting and gravity): largest error of k and r.

Prints a markdown table with wall times and the machine; ``--write`` rewrites its section of
``docs/performance.md``. A script, not a test: it asserts nothing.

Usage::

    python bench/osim_round_trip.py                       # 2 s and 5 s, accuracies 1e-9 1e-10 1e-11
    python bench/osim_round_trip.py --durations 2 --accuracies 1e-10
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))
sys.path.insert(0, str(HERE))

from performance_doc import machine, machine_lines, publish  # noqa: E402

from pilotdyn.cli import main  # noqa: E402
from pilotdyn.io.hdf5 import write_experiment  # noqa: E402
from pilotdyn.io.opensim import prescribed_seat_motion, simulate_arm_osim, write_arm_osim  # noqa: E402
from pilotdyn.io.scenario import load_preset  # noqa: E402
from pilotdyn.model.dynamics import imposed_law  # noqa: E402
from pilotdyn.simulation.excitation import seat_motion  # noqa: E402
from pilotdyn.simulation.experiment import simulate  # noqa: E402

SECTION = "## OpenSim round trip (bench/osim_round_trip.py)"
G = np.array([0.0, 0.0, -9.81])


def rel_rms(a, b) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean((b - b.mean(axis=0)) ** 2)))


def one(duration: float, accuracy: float, folder: Path) -> dict:
    s = load_preset("table6")
    mech = s.model.build_mechanism()
    law = imposed_law(mech, s.test.law, G)
    sm = seat_motion(s.test.excitation, duration + 0.5, 1.0 / s.test.sample_rate)
    osim_path = folder / f"arm_{duration:g}_{accuracy:g}.osim"
    write_arm_osim(osim_path, mech, law, s.model.mounts, sm.time, sm.position, gravity=G)
    t0 = time.perf_counter()
    o = simulate_arm_osim(osim_path, duration, s.test.sample_rate, accuracy=accuracy, progress=False)
    t_osim = time.perf_counter() - t0
    t0 = time.perf_counter()
    ref = simulate(mech, law, prescribed_seat_motion(sm.time, sm.position), s.model.mounts, duration=duration,
                   sample_rate=s.test.sample_rate, gravity=G, preload="law", progress=False)
    t_pd = time.perf_counter() - t0
    imu = max(rel_rms(getattr(o.imus[n], c), getattr(ref.imus[n], c)) for n in o.imus
              for c in ("position", "orientation", "specific_force", "angular_velocity"))
    h5 = folder / "opensim.h5"
    write_experiment(h5, o)
    out = folder / "RESULT.json"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        status = main(["identify", str(h5), "--law", "lvi-bias", "--model", str(osim_path), "-o", str(out)])
    if status != 0:
        raise SystemExit(f"identify failed ({status})")
    res = json.loads(out.read_text())
    labels = [p.label for p in law.parameters]
    err = {"k": 0.0, "r": 0.0}
    for p in res["parameters"]:
        if p["name"] in err:
            want = law.values[labels.index(f"{p['joint']}.{p['name']}")]
            err[p["name"]] = max(err[p["name"]], abs(p["value"] / want - 1))
    return {"duration": duration, "accuracy": accuracy, "t_osim": t_osim, "t_pd": t_pd,
            "collective": rel_rms(o.collective_angle, ref.collective_angle), "imu": imu,
            "k": 100 * err["k"], "r": 100 * err["r"]}


def markdown(rows) -> str:
    lines = [SECTION, "",
             "`table6`'s mechanism and law (equilibrium preload under 9.81 m/s^2) exported, simulated by "
             "OpenSim 4.6 (`Manager`, IMU components) and by pilotdyn on the same prescribed seat motion, "
             "then identified from the OpenSim record by `pilotdyn identify --law lvi-bias --model ARM.osim`:",
             "",
             "| record (s) | OpenSim accuracy | OpenSim wall (s) | pilotdyn wall (s) | collective, RMS diff / RMS "
             "| IMU channels, largest RMS diff / RMS | largest k error (%) | largest r error (%) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['duration']:g} | {r['accuracy']:g} | {r['t_osim']:.2f} | {r['t_pd']:.2f} | "
                     f"{r['collective']:.1e} | {r['imu']:.1e} | {r['k']:.2g} | {r['r']:.2g} |")
    import opensim

    import os

    threads = ", ".join(f"{k}={os.environ.get(k, 'unset')}" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"))
    info = {**machine(), "opensim": opensim.__version__, "threads": threads}
    lines += machine_lines(info, "bench/osim_round_trip.py")
    return "\n".join(lines)


def main_bench(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--durations", type=float, nargs="+", default=[2.0, 5.0])
    parser.add_argument("--accuracies", type=float, nargs="+", default=[1e-9, 1e-10, 1e-11])
    parser.add_argument("--write", action="store_true", help="rewrite the section of docs/performance.md")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        rows = [one(d, a, Path(tmp)) for d in args.durations for a in args.accuracies]
    text = markdown(rows)
    publish(text, SECTION, args.write)
    return 0


if __name__ == "__main__":
    sys.exit(main_bench())
