"""``pilotdyn study`` and ``pilotdyn study-report`` (docs/study.md)."""

from __future__ import annotations

import signal
import sys

from ..errors import PilotdynError, Terminated

__all__ = ["register_cli"]


def _needs_study_extra():
    try:
        import distributed  # noqa: F401
        import pyarrow  # noqa: F401
        import threadpoolctl  # noqa: F401
    except ImportError as exc:
        raise PilotdynError(f"pilotdyn study needs the 'study' extra ({exc.name} is missing): "
                            "pip install 'pilotdyn[study]'") from None


def _cmd_study(args) -> int:
    from ..studies.study import load_study, run_study

    _needs_study_extra()
    if args.workers is not None and args.scheduler is not None:
        raise PilotdynError("give either --workers N (a local cluster) or --scheduler ADDRESS, not both")
    if args.workers is not None and args.workers < 1:
        raise PilotdynError(f"--workers must be at least 1, got {args.workers}")
    study = load_study(args.study)
    try:
        run = run_study(study, args.output, workers=args.workers, scheduler=args.scheduler,
                        retry_failed=args.retry_failed, task_size=args.task_size)
    except (KeyboardInterrupt, Terminated) as exc:
        how = "interrupted" if isinstance(exc, KeyboardInterrupt) else \
            f"terminated by signal {signal.Signals(exc.signum).name}"
        print(f"pilotdyn: study {how}; the finished cases are in {args.output} (rerun the same "
              f"command to run the rest)", file=sys.stderr)
        return 130 if isinstance(exc, KeyboardInterrupt) else 128 + exc.signum
    done = run.cases - run.failed
    print(f"{study.name}: {run.cases} cases ({run.skipped} already in {args.output}, {run.ran} run now"
          + (f" on {run.workers} workers" if run.ran else "") + f" in {run.wall_time:.1f} s); "
          f"{done} ok, {run.failed} failed" + ("" if run.complete else "; incomplete, rerun to finish"))
    return 0


def _cmd_study_report(args) -> int:
    from ..report.study import write_study_report

    _needs_study_extra()
    summary = write_study_report(args.results, args.output)
    print(summary)
    return 0


def register_cli(subparsers) -> None:
    """Add ``pilotdyn study`` and ``pilotdyn study-report`` to the command line's subparsers."""
    p = subparsers.add_parser(
        "study", help="Monte Carlo / population study over a grid of scenarios, on Dask; results in Parquet",
        description="Expand STUDY.toml (base scenario, law, seeds, [grid] of dotted scenario keys, [draws] "
                    "of subjects, identification options: docs/study.md) into cases and run them on a Dask "
                    "cluster, the cases of one exact simulation batched into tasks. Finished cases are written as they arrive; a rerun of the "
                    "same command skips the cases already in the output and runs the rest.")
    p.add_argument("study", help="study file (TOML)")
    p.add_argument("-o", "--output", required=True, help="RESULTS.parquet to write (one row per case)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes of the local Dask cluster, one thread each (default: the usable cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run on an existing Dask cluster, e.g. tcp://head:8786, instead of a local one")
    p.add_argument("--retry-failed", action="store_true",
                   help="also rerun the cases stored with status 'failed' (default: keep them)")
    p.add_argument("--task-size", type=int, default=8, metavar="N",
                   help="most cases per Dask task, all of one exact simulation (default 8)")
    p.set_defaults(func=_cmd_study)

    p = subparsers.add_parser(
        "study-report", help="error distributions, interval coverage, table, figures and HTML of a study",
        description="Summarise RESULTS.parquet of pilotdyn study: per parameter and grid point the error "
                    "distribution, the coverage of the 95 %% intervals, a table in the paper's layout, PNG "
                    "figures and report.html (docs/study.md).")
    p.add_argument("results", help="RESULTS.parquet of pilotdyn study")
    p.add_argument("-o", "--output", required=True, help="folder to write (created if missing)")
    p.set_defaults(func=_cmd_study_report)
