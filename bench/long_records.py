"""Long records through the four commands: wall time and peak memory against record length.

For each record length (default 30, 300 and 600 s of the ``table6`` preset at 200 Hz) the
commands ``pilotdyn simulate``, ``identify`` (plain route, ``--law lvi-bias``),
``reconstruct`` and ``validate`` run one after the other, each in a fresh Python process,
which reports its own peak resident set size (``resource.getrusage(RUSAGE_SELF).ru_maxrss``,
imports included) and wall time. Prints a markdown block with the figures, the growth of the
peak per second of record, and the machine.

Usage::

    python bench/long_records.py                 # print the markdown block
    python bench/long_records.py --write         # also rewrite its section of docs/performance.md
    python bench/long_records.py --durations 30 600

This is a script, not a test: it asserts nothing about speed or memory.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

from performance_doc import DOC, machine, machine_lines, publish  # noqa: E402

SECTION = "## Long records: memory and time per command (bench/long_records.py)"

# runs one pilotdyn command in this process and reports its peak RSS and wall time as JSON
CHILD = r"""
import json, resource, sys, time
t = time.perf_counter()
from pilotdyn.cli import main
status = main(sys.argv[2:])
wall = time.perf_counter() - t
peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
with open(sys.argv[1], "w") as f:
    json.dump({"status": status, "wall_s": wall, "peak_mb": peak_kb / 1024.0}, f)
"""


def run_command(argv: list, env: dict) -> dict:
    with tempfile.NamedTemporaryFile("r", suffix=".json", delete=False) as fh:
        report = fh.name
    try:
        proc = subprocess.run([sys.executable, "-c", CHILD, report, *argv], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        if proc.returncode != 0:
            raise SystemExit(f"pilotdyn {' '.join(argv)} failed ({proc.returncode}):\n{proc.stderr}")
        with open(report, encoding="utf-8") as f:
            return json.load(f)
    finally:
        os.unlink(report)


def run(durations, preset: str, work: Path) -> list:
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    base = (ROOT / "src" / "pilotdyn" / "presets" / f"{preset}.toml").read_text(encoding="utf-8")
    rows = []
    for d in durations:
        scen = work / f"s{d:g}.toml"
        lines = [f"duration = {float(d)}" if ln.startswith("duration") else ln for ln in base.splitlines()]
        scen.write_text("\n".join(lines) + "\n", encoding="utf-8")
        exp, res, mot, out = (work / f"{n}{d:g}{ext}" for n, ext in
                              (("e", ".h5"), ("r", ".json"), ("m", ".h5"), ("v", "")))
        steps = [("simulate", ["simulate", str(scen), "-o", str(exp)]),
                 ("identify", ["identify", str(exp), "--law", "lvi-bias", "-o", str(res)]),
                 ("reconstruct", ["reconstruct", str(exp), "-o", str(mot)]),
                 ("validate", ["validate", str(res), str(exp), "-o", str(out)])]
        row = {"duration": d}
        for name, argv in steps:
            print(f"{d:g} s: {name} ...", file=sys.stderr, flush=True)
            row[name] = run_command(argv, env)
        row["file_mb"] = exp.stat().st_size / 2 ** 20
        rows.append(row)
    return rows


def markdown(rows: list, info: dict, preset: str) -> str:
    names = ("simulate", "identify", "reconstruct", "validate")
    lines = [SECTION, "",
             f"Preset `{preset}` lengthened to each duration (200 Hz), every command in a fresh "
             "process (peak resident set size of the process, imports included, "
             "`getrusage(RUSAGE_SELF).ru_maxrss`; wall time from before the imports). `identify` is "
             "the plain route (`--law lvi-bias`, reconstruction included), `validate` re-simulates "
             "twice (identified and imposed law) and identifies three N4SID models. One run each.", "",
             "| record | samples | file MB | " + " | ".join(f"{n}: peak MB / wall s" for n in names) + " |",
             "|---|---|---|" + "---|" * len(names)]
    for r in rows:
        lines.append(f"| {r['duration']:g} s | {int(r['duration'] * 200) + 1} | {r['file_mb']:.1f} | " + " | ".join(
            f"{r[n]['peak_mb']:.0f} / {r[n]['wall_s']:.1f}" for n in names) + " |")
    if len(rows) >= 2:
        a, b = rows[0], rows[-1]
        span = b["duration"] - a["duration"]
        lines += ["", f"Growth of the peak from {a['duration']:g} s to {b['duration']:g} s, per second of "
                  "record: " + ", ".join(f"{n} {(b[n]['peak_mb'] - a[n]['peak_mb']) / span:.2f} MB/s" for n in names)
                  + f"; the experiment file grows by {(b['file_mb'] - a['file_mb']) / span:.2f} MB/s."]
    lines += machine_lines(info, "bench/long_records.py")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", type=float, nargs="+", default=[30.0, 300.0, 600.0],
                    help="record lengths, s (default 30 300 600)")
    ap.add_argument("--preset", default="table6", help="built-in scenario (default table6)")
    ap.add_argument("--write", action="store_true", help=f"rewrite the section '{SECTION[3:]}' of docs/performance.md")
    ap.add_argument("--doc", type=Path, default=DOC, help="document to update with --write")
    args = ap.parse_args(argv)
    info = machine()
    info["threads"] = (f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, "
                       f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")
    with tempfile.TemporaryDirectory(prefix="pilotdyn-long-") as tmp:
        rows = run(args.durations, args.preset, Path(tmp))
    block = markdown(rows, info, args.preset)
    publish(block, SECTION, args.write, args.doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
