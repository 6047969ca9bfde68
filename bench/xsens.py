"""Reading an Xsens MT Manager export: ``read_xsens`` on the long file of the tests.

``tests/data/xsens/MT_012005D6_031-000_00B421AF.txt`` (3369 samples at 100 Hz, 33.7 s,
all columns). A timed run is one whole ``read_xsens(path)`` call (header, columns, time,
orientation), after one warm-up read; the median of ``--runs`` runs is reported, with 1
BLAS thread (threadpoolctl). Prints markdown; ``--write`` rewrites the section of
``docs/performance.md`` headed below. The speed target (< 1 s) was a timed test before.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))
sys.path.insert(0, str(HERE))

from performance_doc import DOC, machine, machine_lines, publish  # noqa: E402

SECTION = "## Xsens import (bench/xsens.py)"
LONG = HERE.parent / "tests" / "data" / "xsens" / "MT_012005D6_031-000_00B421AF.txt"
TARGET_S = 1.0


def main(argv=None) -> int:
    from threadpoolctl import threadpool_limits

    from pilotdyn.io.xsens import read_xsens

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7, help="timed runs (median)")
    ap.add_argument("--write", action="store_true", help=f"rewrite '{SECTION}' in {DOC}")
    args = ap.parse_args(argv)
    with threadpool_limits(limits=1):
        rec = read_xsens(LONG)                           # warm-up
        times = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            read_xsens(LONG)
            times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    lines = [SECTION, "",
             f"`read_xsens` on `tests/data/xsens/{LONG.name}`: {rec.time.size} samples at "
             f"{rec.update_rate_hz:g} Hz ({rec.time[-1]:.2f} s), {len(rec.columns)} columns; 1 thread, "
             f"one warm-up read.", "",
             "| quantity | value |", "|---|---|",
             f"| `read_xsens()` wall time, median of {len(times)} | **{med:.3f} s** |",
             f"| target | < {TARGET_S:g} s ({'met' if med < TARGET_S else 'missed'}) |",
             f"| fastest run | {min(times):.3f} s |",
             "| runs (s) | " + ", ".join(f"{t:.3f}" for t in times) + " |",
             f"| per sample | {1e6 * med / rec.time.size:.1f} µs |"]
    info = machine()
    lines += machine_lines(info, "bench/xsens.py")
    text = "\n".join(lines)
    publish(text, SECTION, args.write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
