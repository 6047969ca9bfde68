"""Coverage of identify's intervals under a body-model error (issue 11, items 3 and 5).

For each case (table6 lvi-bias, table12 lvo-bias, the issue-15 female lvo-bias case), each
draw simulates a record whose true body has every segment's mass, centre of mass and inertia
drawn within +-SPREAD (uniform, ``[model_error] seed/spread``), identifies it with the nominal
body model by the plain command (``identify --law KIND``, default --body-uncertainty) and counts
the parameter-draw pairs whose 95 % interval covers the truth, and those off by more than 2 %
without a flag. Then the single model errors of item 5 (shoulder +-2 cm, grip +-1 cm,
collective mass +-10 %, gravity 9.81) on table6. Prints the tables of docs/model-error.md and,
with --write, writes docs/figures/model-error-sensitivity.png (otherwise the figure goes to the
run's temporary folder).

    PYTHONPATH=src python3 bench/model_error.py [--draws 20] [--duration 8] [--write]
"""

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pilotdyn.cli import main
from pilotdyn.io.scenario import load_preset
from pilotdyn.progress import progress_bar

ROOT = Path(__file__).resolve().parent.parent


def case_texts():
    female = (ROOT / "bench/cases/female-lvo.toml").read_text()
    female = female.replace('subject_file = "female.toml"', f'subject_file = "{ROOT / "bench/cases/female.toml"}"')
    return {"table6": (load_preset("table6").text, "lvi-bias"),
            "table12": (load_preset("table12").text, "lvo-bias"),
            "female-lvo": (female, "lvo-bias")}


def run(text, law, extra, duration, work, tag, uncertainty=None):
    text = text.replace("duration = 30.0", f"duration = {duration}")
    scen = work / f"{tag}.toml"
    scen.write_text(text + "\n[model_error]\n" + extra + "\n")
    h5, out = work / f"{tag}.h5", work / f"{tag}.json"
    quiet = open("/dev/null", "w")
    old = sys.stdout
    sys.stdout = quiet
    try:
        assert main(["simulate", str(scen), "-o", str(h5)]) == 0
        args = ["identify", str(h5), "--law", law, "-o", str(out)]
        if uncertainty is not None:
            args += ["--body-uncertainty", uncertainty]
        assert main(args) == 0
    finally:
        sys.stdout = old
    return json.loads(out.read_text())


def score(result):
    rows = []
    for p in result["parameters"]:
        err = p["value"] - p["imposed"]
        rel = abs(err) / abs(p["imposed"]) if p["imposed"] else np.inf
        rows.append({"label": f"{p['joint']}.{p['name']}.{p['coordinate']}", "covered": abs(err) <= 1.96 * p["stderr"],
                     "off2": rel > 0.02, "flagged": bool(p["flags"]),
                     "covered_noise": abs(err) <= 1.96 * p.get("stderr_fit", p["stderr"])})
    return rows


def main_bench():
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--spread", type=float, default=0.10)
    ap.add_argument("--write", action="store_true",
                    help="write the sensitivity figure to docs/figures (default: beside the run's files, "
                         "so a check run leaves the documented figure alone)")
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="pilotdyn-model-error-"))
    t0 = time.time()
    summary = {}
    cases = case_texts()
    for name, (text, law) in cases.items():
        rows = []
        with progress_bar(a.draws, None, desc=name, unit="draw") as bar:
            for d in range(a.draws):
                rows += score(run(text, law, f"seed = {d + 1}\nspread = {a.spread}", a.duration, work, f"{name}-{d}"))
                bar.update(1)
        cov = np.mean([r["covered"] for r in rows])
        cov_n = np.mean([r["covered_noise"] for r in rows])
        unflagged = sum(r["off2"] and not r["flagged"] for r in rows)
        off = sum(r["off2"] for r in rows)
        summary[name] = {"pairs": len(rows), "coverage": float(cov), "coverage_noise_only": float(cov_n),
                         "off_2_percent": off, "off_2_percent_unflagged": unflagged}
        print(f"{name}: {len(rows)} pairs, coverage {100 * cov:.1f} % (noise part only {100 * cov_n:.1f} %), "
              f"{off} off by > 2 %, {unflagged} of them unflagged", flush=True)
    singles = {"shoulder +2 cm x": "shoulder = [0.02, 0.0, 0.0]", "shoulder +2 cm z": "shoulder = [0.0, 0.0, 0.02]",
               "grip +1 cm": "grip_offset = 0.01", "collective mass +10 %": "collective = { mass = 1.1 }",
               "gravity 9.81": "gravity = 9.81", "forearm mass -2 %": "forearm = { mass = 0.98 }"}
    text, law = cases["table6"]
    effects = {}
    for label, extra in singles.items():
        r = run(text, law, extra, a.duration, work, "single")
        effects[label] = {f"{p['joint']}.{p['name']}.{p['coordinate']}": (p["error_percent"],
                          abs(p["value"] - p["imposed"]) <= 1.96 * p["stderr"], p["flags"]) for p in r["parameters"]}
        moved = {k: v for k, v in effects[label].items() if v[0] is not None and abs(v[0]) > 2}
        print(f"table6, {label}: > 2 %: " + (", ".join(f"{k} {v[0]:+.1f} % ({'covered' if v[1] else 'NOT covered'}"
                                                      f"{', flagged' if v[2] else ''})" for k, v in moved.items()) or "none"))
    # sensitivity figure: table6 nominal record
    r = run(text, law, "forearm = { mass = 1.0 }", a.duration, work, "nominal")
    sens = r["body_uncertainty"]["sensitivity_per_percent"]
    labels = list(sens)
    quantities = r["body_uncertainty"]["quantities"]
    values = {p["joint"] + "." + p["name"] + "." + p["coordinate"]: p["value"] for p in r["parameters"]}
    M = np.array([[100 * sens[lab][q] / abs(v) if v else np.nan for q in quantities]
                  for lab, v in zip(labels, values.values())])
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 6))
    im = ax.imshow(np.sign(M) * np.log10(1 + np.abs(M)), cmap="RdBu_r", vmin=-3, vmax=3)
    ax.set_xticks(range(len(quantities)), quantities, rotation=60, ha="right")
    ax.set_yticks(range(len(labels)), labels)
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            ax.text(j, i, f"{M[i, j]:.2g}", ha="center", va="center", fontsize=6)
    ax.set_title("table6 (lvi-bias): % change of each estimate per 1 % of each body quantity")
    fig.colorbar(im, label="sign * log10(1 + |%/%|)")
    fig.tight_layout()
    out = (ROOT / "docs/figures" if a.write else Path(work)) / "model-error-sensitivity.png"
    fig.savefig(out, dpi=110)
    print(f"{out}; sensitivity table (% per %):")
    print("| parameter | " + " | ".join(quantities) + " |")
    print("|---|" + "---|" * len(quantities))
    for lab, row in zip(labels, M):
        print(f"| {lab} | " + " | ".join(f"{x:.3g}" for x in row) + " |")
    print(json.dumps(summary))
    print(f"wall {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main_bench()
