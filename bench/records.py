"""One law from several records over noise seeds (issue 15 item 4): errors, calibration, coverage.

    PYTHONPATH=src python3 bench/records.py LEVEL SEEDS [--records A,B,C,D] [--design DIR] [--json FILE]
        [--cocontraction 6 NUMBERS] [--estimate-cocontraction]

The records are the female case of issue 15 (bench/cases/female-lvo.toml) at the collective
positions of --design DIR (record-*.toml written by ``pilotdyn design``), or by default at
four positions: the default (35 deg, hinge (-0.15, 0.33, -0.10)), 50 deg elevation, the
hinge 6 cm higher, the hinge 6 cm aft. Each record is simulated once; per seed every record
gets an independent noise draw on every channel, is reconstructed and the law identified by
``identify_records`` (method impedance-stack). Also printed: the stack's reduced chi-square per
seed against the consistency test's threshold, and how often the records were called
inconsistent (the false-alarm rate on clean records, the detection rate with --cocontraction).
Figures in docs/identifiability.md.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from pilotdyn.estimation.reconstruction import reconstruct
from pilotdyn.estimation.records import identify_records
from pilotdyn.io.scenario import load_scenario
from pilotdyn.progress import progress_bar
from pilotdyn.simulation.measurement import apply_measurement_noise
from pilotdyn.simulation.run import run_scenario
from pilotdyn.studies.design import reference_postures

HERE = Path(__file__).resolve().parent


def default_scenarios():
    """The four default records: reference_postures of the female case."""
    return reference_postures(load_scenario(HERE / "cases" / "female-lvo.toml"))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("level")
    ap.add_argument("seeds", type=int)
    ap.add_argument("--records", default=None, help="indices of the default records, e.g. 0,1")
    ap.add_argument("--design", default=None, help="folder of record-*.toml from pilotdyn design")
    ap.add_argument("--law", default="lvo-bias")
    ap.add_argument("--json", default=None)
    ap.add_argument("--cocontraction", default=None,
                    help="6 numbers, N m (shoulder x y z, elbow z, wrist x y): co-contraction in every record")
    ap.add_argument("--impedance-order", default="first", choices=["first", "second", "auto"],
                    help="each record's impedance fit (identify_records impedance_order)")
    ap.add_argument("--estimate-cocontraction", action="store_true",
                    help="identify_records(cocontraction='common'): estimate a co-contraction common to the records")
    a = ap.parse_args(argv)
    if a.design:
        scenarios = [load_scenario(p) for p in sorted(Path(a.design).glob("record-*.toml"))]
    else:
        scenarios = default_scenarios()
        if a.records:
            scenarios = [scenarios[int(i)] for i in a.records.split(",")]
    if a.cocontraction:
        cc = np.array([float(x) for x in a.cocontraction.split(",")])
        scenarios = [sc.with_test(cocontraction=cc) for sc in scenarios]
    t0 = time.time()
    recs = []
    for sc in scenarios:
        ex = run_scenario(sc, progress=False, noise_level="none")
        recs.append((sc, ex, sc.model.build_mechanism()))
    g = recs[0][1].truth.gravity
    truth = recs[0][1].truth.law
    vals, ses, imp_err, chi2s, flagged = [], [], [], [], []
    bar = progress_bar(a.seeds, None, "seeds", "seed")
    for seed in range(1, a.seeds + 1):
        bar.update(1)
        motions, seats = [], []
        for r, (sc, ex, mech) in enumerate(recs):
            exp = ex if a.level == "none" else apply_measurement_noise(ex, a.level, 1000 * seed + r, sc.test.noise.cutoff, "all")
            motions.append(reconstruct(mech, exp, gravity=g))
            seats.append(exp.seat_position)
        res = identify_records([m for _, _, m in recs], motions, a.law, g, seat_positions=seats,
                               cocontraction="common" if a.estimate_cocontraction else "none",
                               impedance_order=a.impedance_order)
        chi2s.append(res.reduced_chi2)
        flagged.append(res.reduced_chi2 > res.chi2_threshold)
        vals.append(res.values)
        ses.append(res.stderr)
        d = res.to_dict(None, [ex.truth.law for _, ex, _ in recs], [m for _, _, m in recs], g)
        imp_err.append(max(rec["impedance"]["largest_error_percent"] for rec in d["records"]))
    bar.close()
    vals, ses = np.array(vals), np.array(ses)
    ref = np.array([truth.parameter_value(p) for p in res.parameters])
    err = 100 * (vals - ref) / ref
    rows = []
    print(f"{len(recs)} records, law {a.law}, noise {a.level} on every channel, {a.seeds} seeds, "
          f"{time.time() - t0:.0f} s; largest impedance error over records and seeds {max(imp_err):.2f} %")
    print(f"{'parameter':<14}{'imposed':>9}{'mean err %':>12}{'mean |err| %':>14}{'mean se %':>11}"
          f"{'spread/se':>11}{'95% cover':>11}")
    for j, p in enumerate(res.parameters):
        spread = vals[:, j].std(ddof=1) if a.seeds > 1 else float("nan")
        cover = float(np.mean(np.abs(vals[:, j] - ref[j]) <= 1.96 * ses[:, j]))
        row = {"parameter": p.label, "imposed": float(ref[j]), "mean_error_percent": float(err[:, j].mean()),
               "mean_abs_error_percent": float(np.abs(err[:, j]).mean()),
               "mean_stderr_percent": float(100 * ses[:, j].mean() / ref[j]),
               "spread_over_stderr": float(spread / ses[:, j].mean()), "coverage95": cover}
        rows.append(row)
        print(f"{p.label:<14}{ref[j]:>9.4g}{row['mean_error_percent']:>+12.2f}{row['mean_abs_error_percent']:>14.2f}"
              f"{row['mean_stderr_percent']:>11.2f}{row['spread_over_stderr']:>11.2f}{cover:>11.2f}")
    allcover = float(np.mean(np.abs(vals - ref) <= 1.96 * ses))
    print(f"coverage of the 95 % intervals over every parameter-seed pair: {allcover:.2f}")
    print(f"reduced chi-square per seed: {' '.join(f'{c:.2f}' for c in chi2s)}; threshold {res.chi2_threshold:.3f} "
          f"(dof {res.dof}); records called inconsistent in {sum(flagged)} of {len(flagged)} seeds")
    if res.cocontraction is not None:
        print(f"last seed's common co-contraction estimate (N m): {np.round(res.cocontraction[0], 3).tolist()} "
              f"± {np.round(res.cocontraction[1], 3).tolist()}")
    if a.json:
        Path(a.json).write_text(json.dumps({"level": a.level, "seeds": a.seeds, "records": len(recs),
                                            "parameters": rows, "coverage95_all": allcover,
                                            "largest_impedance_error_percent": max(imp_err),
                                            "reduced_chi2": chi2s, "chi2_threshold": res.chi2_threshold,
                                            "dof": res.dof, "inconsistent_seeds": int(sum(flagged))}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
