"""Experiment design on the female case of issue 15, and its check over noise seeds.

    PYTHONPATH=src python3 bench/design.py design DIR [--records 4] [--noise low]
        pilotdyn design on bench/cases/female-lvo.toml: prints the chosen postures and every
        parameter's predicted relative standard error (the figures of docs/identifiability.md).
    PYTHONPATH=src python3 bench/design.py plot OUT.png LABEL=RESULT.json [LABEL=RESULT.json ...]
        bar chart of the mean absolute error and mean standard error per parameter from
        bench/records.py --json outputs (docs/figures/identifiability.png).

The check itself is bench/records.py LEVEL SEEDS --design DIR (the designed records) against
bench/records.py LEVEL SEEDS (four hand-picked postures).
"""

import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def design(argv):
    import argparse

    from pilotdyn.io.scenario import load_scenario
    from pilotdyn.studies.design import design_records, write_design

    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--records", type=int, default=4)
    ap.add_argument("--noise", default="low")
    ap.add_argument("--law", default="lvo-bias")
    a = ap.parse_args(argv)
    sc = load_scenario(HERE / "cases" / "female-lvo.toml")
    t0 = time.time()
    d = design_records(sc, a.law, a.records, level=a.noise)
    write_design(d, sc, a.out, a.law)
    print(f"D-optimal design of {len(d.chosen)} records in {time.time() - t0:.0f} s (noise {a.noise}):")
    from pilotdyn.studies.design import excitation_label

    for c, e in zip(d.chosen, d.excitations):
        print(f"  elevation {np.rad2deg(c.elevation):.0f} deg, hinge {np.round(c.hinge, 3).tolist()} m, "
              f"elbow flexion {c.elbow_deg:.0f} deg, excitation {excitation_label(*e)}")
    print("  candidate excitations at the scenario's posture, standard errors of (K11, K12, K22, R11, R12, R22), SI:")
    for label, cov in d.excitation_covariances.items():
        print(f"    {label:<20}" + " ".join(f"{x:8.3g}" for x in np.sqrt(np.diag(cov))))
    for j, p in enumerate(d.parameters):
        flag = "  undeterminable" if p.label in d.suggestions else ""
        print(f"  {p.label:<14} predicted relative se {100 * d.predicted_stderr[j] / d.prior[j]:6.2f} %{flag}")
    return 0


def plot(argv):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = argv[0]
    runs = [(s.split("=", 1)[0], json.loads(Path(s.split("=", 1)[1]).read_text())) for s in argv[1:]]
    labels = [r["parameter"] for r in runs[0][1]["parameters"]]
    x = np.arange(len(labels))
    w = 0.8 / len(runs)
    fig, ax = plt.subplots(figsize=(11, 4.2))
    for i, (name, data) in enumerate(runs):
        err = [r["mean_abs_error_percent"] for r in data["parameters"]]
        se = [r["mean_stderr_percent"] for r in data["parameters"]]
        ax.bar(x + (i - (len(runs) - 1) / 2) * w, err, w, label=f"{name}: mean |error|")
        ax.scatter(x + (i - (len(runs) - 1) / 2) * w, se, color="k", marker="_", s=120, zorder=3)
    ax.axhline(5, color="r", lw=0.8, ls="--")
    ax.axhline(10, color="r", lw=0.8, ls=":")
    ax.set_xticks(x, labels, rotation=45, ha="right")
    ax.set_yscale("log")
    ax.set_ylabel("% of the imposed value")
    levels = " / ".join(dict.fromkeys(str(d["level"]) for _, d in runs))
    ax.set_title(f"lvo-bias from several records, noise {levels} on every channel, "
                 f"{runs[0][1]['seeds']} seeds (bars: mean |error|, black: mean standard error; "
                 "red: 5 % / 10 % targets)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"{out}: {len(runs)} runs")
    return 0


if __name__ == "__main__":
    cmd, rest = sys.argv[1], sys.argv[2:]
    sys.exit({"design": design, "plot": plot}[cmd](rest))
