"""``--inertia estimate`` on imported records: are the combinations called determined covered?

    PYTHONPATH=src python3 bench/inertia_import.py [--seeds 0,1,2,3,4,5] [--duration 8]
        [--body fixed|drawn] [--bootstrap 6] [--imperfections realistic|perfect] [--json FILE]
        [--diagnose] [--noise LEVEL] [--accelerations gyroscopes|accelerometers]

Per seed N: the table6 preset shortened to DURATION s, simulated with a body the estimator
does not have (``fixed``: forearm mass x 1.08, upper-arm centre of mass x 0.94, the case of
tests/test_estimation_uncertainty.py; ``drawn``: ``[model_error] seed = N, spread = 0.10``),
written as a virtual measured test (``pilotdyn export-measured E.h5 -o SET --imperfections
IMPERFECTIONS --seed N``), imported (``pilotdyn import SET/metadata.toml -o M.h5``) and
identified by ``pilotdyn identify M.h5 --law lvi-bias --inertia estimate --noise-draws 0
--no-alignment-uncertainty --accelerations ACCELERATIONS`` with ``--bootstrap 0`` and with
``--bootstrap B``.

For every combination ``c_k`` of the inertial factors RESULT.json gives, its truth is
``v_k . (f_true - 1) / prior``. Printed: per seed and combination the estimate, the fit's
posterior standard error (what main called determined on: singular value >= 1), the standard
error with the chain bootstrap's error, the bias-corrected value and the truth; then, over the
seeds, the 95 % coverage of the combinations called determined, before (posterior, ``s >= 1``)
and after (the chain bootstrap's error included; ``--bootstrap 0``: none determined).

``--noise LEVEL``: no export; the simulated file itself with noise LEVEL on every channel
(``simulate --noise LEVEL --noise-channels all --noise-seed N``), identified by the plain
command (kinematic reconstruction; no chain bootstrap there): before, the posterior's
``s >= 1``; after, what RESULT.json calls determined.

``--diagnose``: on each seed's imported record, the gyro motion (the route's) with each
channel (coordinates, velocities, accelerations, seat acceleration) in turn replaced by the
simulation's truth, aligned in time (the import's static interval; the shift found by least
squares on the velocities), and the power balance with ``--inertia estimate``'s prior fitted
on it: the relative RMS error of each channel and ``|error| / posterior stderr`` of the
combinations with ``s >= 1`` (which channel's error the combinations soak up).
"""

import argparse
import contextlib
import io
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from pilotdyn.cli import main
from pilotdyn.estimation.body_uncertainty import BODY_QUANTITIES
from pilotdyn.io.scenario import load_preset

FIXED = "[model_error]\nforearm = { mass = 1.08 }\nupper_arm = { com = 0.94 }\n"


def quiet(argv):
    with contextlib.redirect_stdout(io.StringIO()) as out, contextlib.redirect_stderr(io.StringIO()):
        status = main(argv)
    if status != 0:
        raise SystemExit(f"pilotdyn {' '.join(argv)} failed ({status}):\n{out.getvalue()}")
    return out.getvalue()


def true_factors(h5):
    """The simulated body's factors relative to the nominal one (the file's ``[model_error]``)."""
    from pilotdyn.io.hdf5 import read_experiment
    from pilotdyn.io.scenario import parse_scenario

    s = parse_scenario(read_experiment(h5).scenario)
    f = s.model_error.applied_factors() if s.model_error is not None else {}
    return np.array([float(f.get(b, {}).get(q, 1.0)) for b, q in BODY_QUANTITIES])


def combos(path, ftrue):
    r = json.loads(Path(path).read_text())["inertia"]
    names = r["quantities"]
    prior = np.array([r["prior"]["stderr"][n] for n in names])
    rows = []
    for c in r["combinations"]:
        v = np.array([c["loadings"][n] for n in names])
        rows.append({"s": c["singular_value"], "value": c["value"], "truth": float(v @ ((ftrue - 1) / prior)),
                     "posterior": c["posterior_stderr"], "stderr": c["stderr"], "determined": c["determined"],
                     "bias_corrected": c.get("bias_corrected"), "chain": r["chain"],
                     "label": " ".join(f"{v[i]:+.2f} {names[i]}" for i in np.argsort(-np.abs(v))[:3])})
    return rows, float(prior[0])


def diagnose(h5, m5, ftrue):
    """The channel-swap table of ``--diagnose`` (module docstring)."""
    from dataclasses import replace

    from scipy.interpolate import make_interp_spline

    from pilotdyn.estimation.identification import identify_power_balance
    from pilotdyn.estimation.inertia import prior_stderr
    from pilotdyn.estimation.reconstruction import motion_from_truth
    from pilotdyn.estimation.route import choose_route, route_motion
    from pilotdyn.io.arm_model import arm_model_of_experiment, with_mounts
    from pilotdyn.io.hdf5 import read_experiment

    sim = read_experiment(h5)
    tm = motion_from_truth(sim)
    exp = read_experiment(m5)
    arm = arm_model_of_experiment(exp, m5)
    exp, mech, g = with_mounts(exp, arm, m5), arm.mechanism, np.asarray(arm.gravity, dtype=float)
    gm = route_motion(mech, exp, choose_route(exp, "lvi-bias"), g, None, progress=False)
    ts = sim.time

    def at(x, t):
        return make_interp_spline(ts, x, k=5)(t)

    def mismatch(shift):
        t = gm.time - shift
        ok = (t > ts[0] + 0.5) & (t < ts[-1] - 0.5)
        return np.sum((at(tm.v, t[ok]) - gm.v[ok]) ** 2) / np.sum(gm.v[ok] ** 2)

    grid = np.arange(0.0, gm.time[-1] - ts[-1] + ts[0] + 0.5, 0.002)
    shift = grid[int(np.argmin([mismatch(x) for x in grid]))]
    t = gm.time - shift
    ok = (t > ts[0] + 0.3) & (t < ts[-1] - 0.3)
    truth = {"q": at(tm.q, t[ok]), "v": at(tm.v, t[ok]), "a": at(tm.a, t[ok]), "sa": at(sim.seat_acceleration, t[ok])}
    gyro = {"q": gm.q[ok], "v": gm.v[ok], "a": gm.a[ok], "sa": gm.seat_acceleration[ok]}
    print(f"  diagnosis ({gm.source} motion, shift {shift:.3f} s): relative RMS error per coordinate")
    for k in ("q", "v", "a", "sa"):
        d, ref = gyro[k] - truth[k], truth[k]
        rms = np.sqrt(np.mean(d**2, 0)) / np.maximum(np.sqrt(np.mean(ref**2, 0)), 1e-12)
        keep = np.sqrt(np.mean(ref**2, 0)) > 1e-9
        print(f"    {k:2s}: " + " ".join(f"{x:.3f}" for x in rms[keep]))
    prior = prior_stderr(0.10)

    def score(name, parts):
        """The combinations identified on the motion ``parts`` (q, v, a, sa): how far each with
        s >= 1 misses the truth, in posterior standard errors."""
        m = replace(gm, time=gm.time[ok], q=parts["q"], v=parts["v"], a=parts["a"], seat_acceleration=parts["sa"])
        c = identify_power_balance(mech, m, "lvi-bias", g, preload="equilibrium", inertia=prior).inertia.combinations
        z = np.abs(c.values - c.directions @ ((ftrue - 1) / prior)) / c.stderr
        det = c.singular_values >= 1.0
        print(f"    {name:24s} {int(det.sum())} with s >= 1, |error|/posterior stderr " +
              " ".join(f"{x:.1f}" for x in z[det]))

    for name, swap in (("truth", ""), ("gyro", "q v a sa"), ("gyro q", "q"), ("gyro v", "v"), ("gyro a", "a"),
                       ("gyro seat acceleration", "sa"), ("gyro q v a, truth seat", "q v a")):
        score(name, {k: (gyro if k in swap.split() else truth)[k] for k in truth})
    # the gyro motion with its accelerations from the accelerometers (smoother's option)
    from pilotdyn.estimation.smoother import gyro_motion

    am = gyro_motion(mech, exp, accelerations="accelerometers", gravity=g)
    acc = {"q": am.q[ok], "v": am.v[ok], "a": am.a[ok], "sa": am.seat_acceleration[ok]}
    d = acc["a"] - truth["a"]
    print("    a from the accelerometers: " + " ".join(
        f"{x:.3f}" for x in np.sqrt(np.mean(d**2, 0)) / np.sqrt(np.mean(truth["a"]**2, 0))))
    for name, src in (("accelerometer a only", {"a": acc}), ("gyro, accelerometer a", {k: acc for k in acc})):
        score(name, {k: src.get(k, truth)[k] for k in truth})


def coverage(rows, key, det):
    picked = [r for r in rows if det(r)]
    hit = [abs(r["value"] - r["truth"]) <= 1.96 * r[key] for r in picked]
    return sum(hit), len(picked)


def run():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="0,1,2,3,4,5")
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--body", choices=("fixed", "drawn"), default="fixed")
    ap.add_argument("--bootstrap", type=int, default=6)
    ap.add_argument("--imperfections", default="realistic")
    ap.add_argument("--json")
    ap.add_argument("--diagnose", action="store_true")
    ap.add_argument("--accelerations", default="gyroscopes", help="identify --accelerations (the gyro motion's)")
    ap.add_argument("--noise", help="simulated noisy records instead of imported ones (a level: low, high)")
    a = ap.parse_args()
    seeds = [int(x) for x in a.seeds.split(",")]
    before, after, nodraw, table = [], [], [], []
    cpu = []
    with tempfile.TemporaryDirectory(prefix="bench-inertia-import-") as tmp:
        work = Path(tmp)
        base = load_preset("table6").with_test(duration=a.duration, sample_rate=200.0)
        text = base.text.replace("duration = 30.0", f"duration = {a.duration}")
        for seed in seeds:
            body = FIXED if a.body == "fixed" else f"[model_error]\nseed = {seed}\nspread = 0.10\n"
            scen, h5, rig, m5 = (work / f"{n}{seed}{e}" for n, e in (("s", ".toml"), ("e", ".h5"), ("set", ""),
                                                                   ("m", ".h5")))
            scen.write_text(text + "\n" + body)
            if a.noise:
                quiet(["simulate", str(scen), "-o", str(h5), "--noise", a.noise, "--noise-channels", "all",
                       "--noise-seed", str(seed)])
                ftrue = true_factors(h5)
                out = work / f"r{seed}.json"
                quiet(["identify", str(h5), "--law", "lvi-bias", "--inertia", "estimate", "-o", str(out)])
                rows, unit = combos(out, ftrue)
                for r in rows:
                    if r["s"] >= 1.0:
                        print(f"  seed {seed}: s = {r['s']:7.3g}  estimate {100 * unit * r['value']:+7.2f} ± "
                              f"{100 * unit * r['posterior']:5.2f} %  truth {100 * unit * r['truth']:+7.2f} %  "
                              f"{'determined' if r['determined'] else 'not determined'} ({r['chain']})  {r['label']}")
                before += rows
                after += rows
                continue
            quiet(["simulate", str(scen), "-o", str(h5)])
            ftrue = true_factors(h5)
            quiet(["export-measured", str(h5), "-o", str(rig), "--imperfections", a.imperfections,
                   "--seed", str(seed)])
            quiet(["import", str(rig / "metadata.toml"), "-o", str(m5)])
            res = {}
            for b in (0, a.bootstrap):
                out = work / f"r{seed}-b{b}.json"
                t0 = time.process_time()
                quiet(["identify", str(m5), "--law", "lvi-bias", "--inertia", "estimate", "--noise-draws", "0",
                       "--no-alignment-uncertainty", "--bootstrap", str(b), "--accelerations", a.accelerations,
                       "-o", str(out)])
                if b:
                    cpu.append(time.process_time() - t0)
                res[b], unit = combos(out, ftrue)
            unit *= 100.0
            print(f"seed {seed}: true factors " + ", ".join(f"{q[0]}.{q[1]} {f:.3f}" for q, f in zip(BODY_QUANTITIES, ftrue)
                                                            if abs(f - 1) > 1e-12))
            for r0, r in zip(res[0], res[a.bootstrap]):
                if r["s"] < 1.0:
                    continue
                print(f"  s = {r['s']:7.3g}  estimate {unit * r['value']:+7.2f} %  posterior ± {unit * r['posterior']:5.2f}"
                      f" ({'determined' if r['s'] >= 1 else 'prior'} on main)  with chain ± {unit * r['stderr']:6.2f}"
                      f" ({'determined' if r['determined'] else 'not determined'})  bias-corrected "
                      f"{unit * r['bias_corrected']:+7.2f}  truth {unit * r['truth']:+7.2f}  {r['label']}")
            if a.diagnose:
                diagnose(h5, m5, ftrue)
            before += res[0]
            after += res[a.bootstrap]
            nodraw += [r["determined"] for r in res[0]]
            table.append({"seed": seed, "true_factors": ftrue.tolist(), "bootstrap_0": res[0],
                          f"bootstrap_{a.bootstrap}": res[a.bootstrap]})
    hb = coverage(before, "posterior", lambda r: r["s"] >= 1.0)
    if a.noise:
        ha = coverage(after, "stderr", lambda r: r["determined"])
        print(f"\n{len(seeds)} seeds, simulated, noise {a.noise} on every channel, body {a.body}, {a.duration:g} s:")
        print(f"  before (posterior, s >= 1): {hb[1]} called determined, {hb[0]} covered by 1.96 posterior stderr")
        print(f"  after: {ha[1]} called determined, {ha[0]} covered")
        return
    ha = coverage(after, "stderr", lambda r: r["determined"])
    hall = coverage(after, "stderr", lambda r: True)
    hbc = sum(abs(r["bias_corrected"] - r["truth"]) <= 1.96 * r["stderr"] for r in after if r["s"] >= 1.0)
    nbc = sum(r["s"] >= 1.0 for r in after)
    print(f"\n{len(seeds)} seeds, {a.imperfections} sensors, body {a.body}, {a.duration:g} s:")
    print(f"  before (posterior, s >= 1): {hb[1]} combinations called determined, {hb[0]} covered by 1.96 posterior stderr")
    print(f"  after (--bootstrap {a.bootstrap}): {ha[1]} called determined, {ha[0]} covered; every combination: "
          f"{hall[0]} of {hall[1]} covered by 1.96 stderr")
    print(f"  after (--bootstrap 0): {sum(nodraw)} called determined")
    errs = [abs(r["bias_corrected"] - r["truth"]) for r in after if r["s"] >= 1.0]
    raw = [abs(r["value"] - r["truth"]) for r in after if r["s"] >= 1.0]
    print(f"  the {nbc} with s >= 1: |value - truth| median {unit * np.median(raw):.1f} %, "
          f"|bias-corrected - truth| median {unit * np.median(errs):.1f} % (max {unit * np.max(errs):.1f} %), "
          f"{hbc} within 1.96 stderr")
    print(f"  identify --bootstrap {a.bootstrap}: median {np.median(cpu):.1f} s CPU")
    if a.json:
        Path(a.json).write_text(json.dumps(table, indent=1))


if __name__ == "__main__":
    run()
