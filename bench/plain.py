"""The plain command on the paper's noisy cases: largest mean error over seeds.

For each seed, exactly what a user types (through ``pilotdyn.cli.main``, in worker processes)::

    pilotdyn simulate --preset CASE --noise-seed SEED [--noise-channels all] -o EXP.h5
    pilotdyn identify EXP.h5 --law lvi-bias -o RESULT.json

then the mean over seeds of each k and r error (RESULT.json's ``error_percent``, against the
imposed law the file carries) and the largest |mean| (the noise study's figure, bound 10 % at
``low``, 25 % at ``high``). Prints markdown; ``--write`` rewrites the section of
``docs/identification.md`` headed below.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))
sys.path.insert(0, str(HERE))

from performance_doc import machine, machine_lines, publish  # noqa: E402

SECTION = "## The plain command on the noisy cases (bench/plain.py)"
DOC = HERE.parent / "docs" / "identification.md"
#: case -> (preset, --noise-channels or None, bound %)
CASES = {"table14": ("table14", None, 10.0), "table16": ("table16", None, 25.0),
         "table14-all": ("table14", "all", 10.0), "table16-all": ("table16", "all", 25.0)}


def one_seed(job) -> dict:
    """Simulate and identify one seed with the plain command; the RESULT.json it wrote."""
    import contextlib
    import io

    from pilotdyn.cli import main

    case, seed = job
    preset, channels, _ = CASES[case]
    with tempfile.TemporaryDirectory() as d:
        exp, res = os.path.join(d, "e.h5"), os.path.join(d, "r.json")
        argv = ["simulate", "--preset", preset, "--noise-seed", str(seed), "-o", exp]
        if channels:
            argv += ["--noise-channels", channels]
        with contextlib.redirect_stdout(io.StringIO()):
            if main(argv) != 0 or main(["identify", exp, "--law", "lvi-bias", "-o", res]) != 0:
                raise RuntimeError(f"{case} seed {seed} failed")
        return json.loads(Path(res).read_text())


def run_case(case: str, seeds: int, workers: int) -> dict:
    with ProcessPoolExecutor(max_workers=workers) as pool:
        results = list(pool.map(one_seed, [(case, s) for s in range(seeds)]))
    rows = []
    for i, p in enumerate(results[0]["parameters"]):
        if p["name"] == "m0":
            continue
        errors = [r["parameters"][i]["error_percent"] for r in results]
        rows.append((f"{p['joint']} {p['name']}", statistics.mean(errors),
                     statistics.stdev(errors) if len(errors) > 1 else 0.0))
    return {"route": results[0]["route"]["label"], "method": results[0]["route"]["method"],
            "rows": rows, "largest": max(abs(m) for _, m, _ in rows)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="noise seeds per case (default 20)")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--write", action="store_true", help=f"rewrite '{SECTION}' in {DOC}")
    args = ap.parse_args(argv)
    out = {}
    for case in args.cases:
        t0 = time.perf_counter()
        out[case] = run_case(case, args.seeds, args.workers)
        out[case]["seconds"] = time.perf_counter() - t0
    lines = [SECTION, "",
             f"`pilotdyn simulate --preset CASE --noise-seed SEED -o EXP.h5` then `pilotdyn identify EXP.h5 "
             f"--law lvi-bias -o RESULT.json`, no other option, seeds 0-{args.seeds - 1}; error % of each k and "
             f"r, mean ± standard deviation over the seeds (`-all`: `--noise-channels all`, noise on every "
             f"channel):", "",
             "| case | route taken | " + " | ".join(name for name, _, _ in out[args.cases[0]]["rows"])
             + " | largest mean | bound | wall time (s) |",
             "|---" * (len(out[args.cases[0]]["rows"]) + 5) + "|"]
    for case, r in out.items():
        bound = CASES[case][2]
        lines.append(f"| {case} | {r['route']}, {r['method']} | "
                     + " | ".join(f"{m:+.3g} ± {s:.2g}" for _, m, s in r["rows"])
                     + f" | **{r['largest']:.3g}** {'met' if r['largest'] <= bound else 'MISSED'} | {bound:g} | "
                     f"{r['seconds']:.0f} |")
    info = machine()
    lines += machine_lines(info, "bench/plain.py")
    text = "\n".join(lines)
    publish(text, SECTION, args.write, DOC)
    return 0


if __name__ == "__main__":
    sys.exit(main())
