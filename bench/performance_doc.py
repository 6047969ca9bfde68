"""The benches' one writer of their documentation sections, and the machine they report.

Every bench prints a markdown section headed ``## Title (bench/NAME.py)``; with ``--write``
it replaces that section of its page (``docs/performance.md`` unless it says otherwise)
through :func:`write_section` (:func:`publish` prints it and writes it), leaving the other
sections as they are. :func:`machine`
describes the computer the figures were measured on, :func:`machine_lines` prints it and
the command that reproduces the section, the same way in every section.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
# benchmark the checkout these scripts live in, whatever pilotdyn happens to be installed
sys.path.insert(0, str(HERE.parent / "src"))

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

import pilotdyn  # noqa: E402
from pilotdyn.io.files import atomic_path  # noqa: E402

#: The page the benches' sections go to by default.
DOC = HERE.parent / "docs" / "performance.md"
#: Its first lines, when a bench creates it.
DOC_HEADER = """# Performance

Wall-clock figures of pilotdyn's hot paths, with the machine they were measured on.
Sections produced by a script are rewritten in place by that script; the others are
written by hand.
"""


def cpu_model() -> str:
    """CPU model name from /proc/cpuinfo (Linux), else what the platform module knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def cores() -> str:
    """``"U usable of L logical"``: the cores this process may run on, of the machine's."""
    logical = os.cpu_count() or 0
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        usable = logical
    return f"{usable} usable of {logical} logical"


def load_average() -> str:
    """The 1- and 5-minute load averages (other work on the machine inflates the figures)."""
    try:
        one, five, _ = os.getloadavg()
    except (AttributeError, OSError):
        return "unknown"
    return f"{one:.2f} (1 min), {five:.2f} (5 min)"


def machine() -> dict:
    """The machine and software the figures are measured with: CPU, cores, OS, versions, date."""
    return {
        "CPU": cpu_model(),
        "cores": cores(),
        "OS": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pinocchio": pin.__version__,
        "pilotdyn": f"{pilotdyn.__version__} from {Path(pilotdyn.__file__).parent}",
        "date": _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
    }


def machine_lines(info: dict, script: str, note: str = "") -> list[str]:
    """The end of a section: the machine (``info``, from :func:`machine`) and how to rerun it.

    Parameters
    ----------
    info : dict
        Name to value, e.g. :func:`machine` with the thread settings added.
    script : str
        The bench, e.g. ``"bench/xsens.py"``.
    note : str
        Appended to the "Reproduce with" sentence (e.g. where the full tables are).

    Returns
    -------
    list of str
        Markdown lines, starting with a blank one.
    """
    return (["", "Machine:", ""] + [f"- {k}: {v}" for k, v in info.items()]
            + ["", f"Reproduce with `python {script}` (add `--write` to update this section){note}.", ""])


def replace_section(text: str, section: str, heading: str) -> str:
    """``text`` with the section headed ``heading`` replaced by ``section`` (appended if absent).

    A section runs from its ``## `` heading to the next ``## `` (or ``# ``) heading or the end.
    """
    lines = text.splitlines(keepends=True)
    start = next((i for i, ln in enumerate(lines) if ln.rstrip() == heading), None)
    body = section if section.endswith("\n") else section + "\n"
    if start is None:
        sep = "" if not text or text.endswith("\n\n") else ("\n" if text.endswith("\n") else "\n\n")
        return text + sep + body
    end = next((j for j in range(start + 1, len(lines))
                if lines[j].startswith("## ") or lines[j].startswith("# ")), len(lines))
    tail = "".join(lines[end:])
    if tail and not body.endswith("\n\n"):
        body += "\n"
    return "".join(lines[:start]) + body + tail


def write_section(text: str, heading: str, doc: Path = DOC) -> None:
    """Rewrite the section headed ``heading`` of ``doc`` with ``text``, atomically.

    Parameters
    ----------
    text : str
        The whole section, its heading line first.
    heading : str
        ``## Title (bench/NAME.py)``, as it stands in ``doc``.
    doc : Path
        The page; created with :data:`DOC_HEADER` if absent. Its other sections are kept.
    """
    doc = Path(doc)
    old = doc.read_text(encoding="utf-8") if doc.exists() else DOC_HEADER
    with atomic_path(doc) as tmp:
        Path(tmp).write_text(replace_section(old, text, heading), encoding="utf-8")
    print(f"updated {doc}", file=sys.stderr)


def publish(text: str, heading: str, write: bool, doc: Path = DOC) -> None:
    """Print a bench's section and, with ``--write`` (``write``), rewrite it in ``doc``
    (:func:`write_section`)."""
    print(text)
    if write:
        write_section(text, heading, doc)
