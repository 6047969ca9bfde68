"""Progress bars of long commands, on a terminal only (stderr)."""

from __future__ import annotations

import sys

__all__ = ["NullBar", "progress_bar"]


class NullBar:
    """A progress bar that shows nothing: the methods of tqdm's bar that pilotdyn calls.

    Returned by :func:`progress_bar` when no bar is shown, so that callers advance and
    close a bar without testing whether there is one.

    Attributes
    ----------
    n : float
        Work done so far (ignored), in the bar's unit.
    """

    def __init__(self):
        self.n = 0.0

    def update(self, n: float = 1) -> None:
        """Advance by ``n`` units (nothing shown)."""
        self.n += n

    def refresh(self) -> None:
        """Redraw (nothing to draw)."""

    def close(self) -> None:
        """Close (nothing to close)."""

    def __enter__(self) -> NullBar:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress_bar(total: float, enabled: bool | None, desc: str = "simulate", unit: str = "s"):
    """A tqdm bar over ``total`` units of work on standard error, or a :class:`NullBar`.

    Both are context managers that close the bar on leaving::

        with progress_bar(duration, progress) as bar:
            ...
            bar.update(1)

    Parameters
    ----------
    total : float
        Length of the work, in ``unit`` (e.g. seconds of record).
    enabled : bool or None
        Show it; None shows it when stderr is a terminal.
    desc : str
        Label printed before the bar.
    unit : str
        Unit of ``total``.

    Returns
    -------
    tqdm.tqdm or NullBar
        A bar with ``update(n)``, ``n`` (settable), ``refresh()`` and ``close()``;
        the :class:`NullBar` (nothing written) when not shown.
    """
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        return NullBar()
    from tqdm import tqdm
    return tqdm(total=total, unit=unit, desc=desc, leave=False, file=sys.stderr,
                bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} " + unit + " [{elapsed}<{remaining}]")
