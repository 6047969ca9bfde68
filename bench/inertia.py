"""The law from the designed records under a wrong body model, nominal against ``--inertia estimate``
(issue 11, item 4).

    PYTHONPATH=src python3 bench/inertia.py DIR [--draws 20] [--duration 30] [--level low]
        [--collective-uncertainty FRACTION] [--json FILE]

DIR holds the records of ``pilotdyn design bench/cases/female-lvo.toml --law lvo-bias --records 4
-o DIR`` (issue 15); bench/cases/female-lvo-design4 is the design the figures of
docs/model-error.md used. Per draw d (1..N) every record is simulated with the same true body, every
segment's mass, centre of mass and inertia drawn within +-SPREAD (``[model_error] seed = d,
spread = SPREAD``, uniform; the collective exact), with noise LEVEL on every channel (seed
1000 d + record), and the four files identified together by the plain command
``pilotdyn identify R1.h5 R2.h5 R3.h5 R4.h5 --law lvo-bias`` (nominal body model) and with
``--inertia estimate`` (default ``--body-uncertainty 0.10``). Prints, per parameter, the mean
absolute error over the draws and the 95 % coverage, for both; the coverage over every
parameter-draw pair; and how many inertial combinations the records determined (the tables of
docs/model-error.md, "Estimating the inertial corrections").
"""

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pilotdyn.cli import main
from pilotdyn.progress import progress_bar

TARGET_K, TARGET_R, TARGET_COVERAGE = 5.0, 15.0, 0.90


def quiet(argv):
    with contextlib.redirect_stdout(io.StringIO()) as out:
        status = main(argv)
    if status != 0:
        raise SystemExit(f"pilotdyn {' '.join(argv)} failed ({status}):\n{out.getvalue()}")
    return out.getvalue()


def modes(a):
    """nominal, estimate (default prior) and, with --collective-uncertainty, estimate-collective."""
    return ("nominal", "estimate") + (("estimate-collective",) if a.collective_uncertainty else ())


def draw(records, d, a, work):
    files = []
    for i, path in enumerate(records, 1):
        text = path.read_text().replace("duration = 30.0", f"duration = {a.duration}")
        scen = work / f"d{d}-r{i}.toml"
        scen.write_text(text + f"\n[model_error]\nseed = {d}\nspread = {a.spread}\n")
        h5 = work / f"d{d}-r{i}.h5"
        quiet(["simulate", str(scen), "-o", str(h5), "--noise", a.level, "--noise-channels", "all",
               "--noise-seed", str(1000 * d + i)])
        files.append(str(h5))
    out = {}
    for mode in modes(a):
        res = work / f"d{d}-{mode}.json"
        t = time.process_time()
        extra = ["--inertia", "nominal"] if mode == "nominal" else ["--inertia", "estimate"]
        if mode == "estimate-collective":
            extra += ["--collective-uncertainty", a.collective_uncertainty]
        quiet(["identify", *files, "--law", a.law, "-o", str(res), *extra])
        out[mode] = json.loads(res.read_text())
        out[mode]["cpu_s"] = time.process_time() - t
    for f in files:
        Path(f).unlink()
    return out


def main_bench(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("design", help="folder of record-*.toml from pilotdyn design")
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--level", default="low")
    ap.add_argument("--spread", type=float, default=0.10)
    ap.add_argument("--law", default="lvo-bias")
    ap.add_argument("--json", default=None)
    ap.add_argument("--collective-uncertainty", default=None,
                    help="also identify with --inertia estimate --collective-uncertainty FRACTION (the collective "
                         "weighed), on the same records")
    a = ap.parse_args(argv)
    records = sorted(Path(a.design).glob("record-*.toml"))
    if not records:
        raise SystemExit(f"{a.design}: no record-*.toml (pilotdyn design writes them)")
    work = Path(tempfile.mkdtemp(prefix="pilotdyn-inertia-"))
    t0 = time.time()
    runs = []
    with progress_bar(a.draws, None, "draws", "draw") as bar:
        for d in range(1, a.draws + 1):
            runs.append(draw(records, d, a, work))
            bar.update(1)
    labels = [f"{p['joint']}.{p['name']}_{p['coordinate']}" for p in runs[0]["nominal"]["parameters"]]
    summary = {"draws": a.draws, "records": len(records), "duration": a.duration, "level": a.level,
               "spread": a.spread, "law": a.law, "collective_uncertainty": a.collective_uncertainty,
               "wall_s": None, "modes": {}}
    print(f"{len(records)} designed records ({a.design}), {a.duration:g} s each, noise {a.level} on every channel, "
          f"every segment's mass, com and inertia within +-{100 * a.spread:g} % (uniform), {a.draws} draws"
          + (f"; --collective-uncertainty {a.collective_uncertainty}" if a.collective_uncertainty else ""))
    for mode in modes(a):
        err = np.array([[p["error_percent"] for p in r[mode]["parameters"]] for r in runs])
        se = np.array([[100 * p["stderr"] / abs(p["imposed"]) if p["stderr"] is not None else np.inf
                        for p in r[mode]["parameters"]] for r in runs])
        covered = np.abs(err) <= 1.96 * se
        names = [p["name"] for p in runs[0][mode]["parameters"]]
        mae = np.abs(err).mean(axis=0)
        ok = [m <= (TARGET_K if n == "k" else TARGET_R) for m, n in zip(mae, names)]
        rows = [{"parameter": lab, "mean_abs_error_percent": float(m), "mean_error_percent": float(e),
                 "mean_stderr_percent": float(s), "coverage95": float(c), "within_target": bool(o)}
                for lab, m, e, s, c, o in zip(labels, mae, err.mean(axis=0), np.median(se, axis=0),
                                              covered.mean(axis=0), ok)]
        m = {"parameters": rows, "coverage95_all": float(covered.mean()),
             "cpu_s_median": float(np.median([r[mode]["cpu_s"] for r in runs]))}
        if mode != "nominal":
            det = [sum(c["determined"] for c in r[mode]["inertia"]["combinations"]) for r in runs]
            fac = np.array([[r[mode]["inertia"]["factors"][q]["value"] for q in r[mode]["inertia"]["quantities"]]
                            for r in runs])
            m["determined_combinations"] = {"min": int(min(det)), "max": int(max(det))}
            m["singular_values_median"] = np.median(
                [[c["singular_value"] for c in r[mode]["inertia"]["combinations"]] for r in runs], axis=0).tolist()
            m["first_combinations"] = [c["loadings"] for c in runs[0][mode]["inertia"]["combinations"][:4]]
            m["factors_mean"] = dict(zip(runs[0][mode]["inertia"]["quantities"], fac.mean(axis=0).tolist()))
        summary["modes"][mode] = m
    est = [m for m in modes(a) if m != "nominal"]
    print("| parameter | nominal: mean abs error % | coverage | "
          + " | ".join(f"`{m}`: mean abs error % | mean error % | median stderr % | coverage" for m in est)
          + " | target |")
    print("|---|---|---|" + "---|---|---|---|" * len(est) + "---|")
    for j, rn in enumerate(summary["modes"]["nominal"]["parameters"]):
        tgt = TARGET_K if rn["parameter"].split(".")[1].startswith("k") else TARGET_R
        cells = []
        for m in est:
            re_ = summary["modes"][m]["parameters"][j]
            cells.append(f"{re_['mean_abs_error_percent']:.2f}{'' if re_['within_target'] else ' (missed)'} | "
                         f"{re_['mean_error_percent']:+.2f} | {re_['mean_stderr_percent']:.2f} | {re_['coverage95']:.2f}")
        print(f"| {rn['parameter']} | {rn['mean_abs_error_percent']:.2f} | {rn['coverage95']:.2f} | "
              + " | ".join(cells) + f" | ≤ {tgt:g} % |")
    for mode in modes(a):
        m = summary["modes"][mode]
        print(f"{mode}: 95 % coverage over every parameter-draw pair {100 * m['coverage95_all']:.1f} % "
              f"(target ≥ {100 * TARGET_COVERAGE:.0f} %); every k within {TARGET_K:g} % and r within {TARGET_R:g} %: "
              f"{'met' if all(r['within_target'] for r in m['parameters']) else 'missed'}; "
              f"identify CPU median {m['cpu_s_median']:.1f} s")
    for mode in est:
        e = summary["modes"][mode]
        print(f"{mode}: inertial combinations determined (singular value >= 1): {e['determined_combinations']['min']}-"
              f"{e['determined_combinations']['max']} of 10; median singular values "
              + ", ".join(f"{s:.3g}" for s in e["singular_values_median"]))
        print(f"{mode}: mean estimated factors " + ", ".join(f"{k} {v:.3f}" for k, v in e["factors_mean"].items()))
    summary["wall_s"] = time.time() - t0
    print(f"wall {summary['wall_s']:.0f} s")
    if a.json:
        Path(a.json).write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main_bench())
