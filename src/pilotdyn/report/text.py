"""Fixed-width text tables for the terminal: columns padded to their widest cell; the rows
of a table of modes (shared with the HTML reports)."""

from __future__ import annotations

from ..model.linearization import match_modes

__all__ = ["MODE_ROW_TOLERANCE", "cell_number", "cell_signed", "mode_rows", "text_table"]

MODE_ROW_TOLERANCE = 0.15
"""Largest ``|s_mode - s| / |s_mode|`` of a pole put on a mode's row (:func:`mode_rows`)."""


def mode_rows(reference, columns, tolerance: float = MODE_ROW_TOLERANCE) -> list:
    """Rows of a table of modes: one per reference mode, then one per mode that pairs with none.

    Each column's modes are paired with the reference modes by
    :func:`pilotdyn.model.linearization.match_modes` (least total pole distance, each pair
    within ``tolerance``), so two modes of near-equal frequencies stay on their own rows
    whatever order a small error puts them in.

    Parameters
    ----------
    reference : sequence of Mode
        The rows' modes (e.g. the linearised mechanism's with the imposed law; Hz,
        dimensionless damping ratio).
    columns : sequence of (sequence of Mode or None)
        The modes of each column (identified poles, linearised modes); None for a missing
        column.
    tolerance : float
        Largest pole distance ``|s_ref - s| / |s_ref|`` of a mode on a reference row
        (dimensionless).

    Returns
    -------
    list of (bool, list of (int or None))
        ``(True, cells)`` for each reference mode in its order, ``(False, cells)`` for each
        mode of a column paired with no reference mode (by column, then in the column's
        order); ``cells[c]`` is the index into ``columns[c]`` of the mode on that row, or None.
    """
    matches = [match_modes(reference, col or [], tolerance=tolerance) for col in columns]
    rows = [(True, [m.index[r] for m in matches]) for r in range(len(reference))]
    for c, m in enumerate(matches):
        for j in m.unmatched_estimate:
            rows.append((False, [j if k == c else None for k in range(len(columns))]))
    return rows


def cell_number(x) -> str:
    """A number for a table cell: 4 significant digits, or 3 in exponent form when small.

    Parameters
    ----------
    x : float or None
        Any unit; None prints ``-``.

    Returns
    -------
    str
    """
    if x is None:
        return "-"
    ax = abs(x)
    return f"{x:.4g}" if ax >= 1e-3 or ax == 0 else f"{x:.3e}"


def cell_signed(x) -> str:
    """A signed number (e.g. an error in %) for a table cell, always with its sign.

    Parameters
    ----------
    x : float or None
        Any unit; None prints ``-``.

    Returns
    -------
    str
    """
    if x is None:
        return "-"
    ax = abs(x)
    return f"{x:+.3g}" if ax >= 1e-3 or ax == 0 else f"{x:+.2e}"


def text_table(header: list, rows: list, align: str, gap: int = 2) -> list:
    """Fixed-width text columns: every cell padded to its column's widest entry.

    Parameters
    ----------
    header : list of list of str
        Header lines, each a list of one cell per column.
    rows : list of list of str or str
        Body rows, one cell per column; a plain ``str`` is a separator-free line
        printed as is (e.g. a note between rows).
    align : str
        One letter per column: ``l`` left, ``r`` right.
    gap : int
        Spaces between columns.

    Returns
    -------
    list of str
        The header lines, a rule of dashes, then the rows (trailing spaces stripped).
    """
    table = [r for r in header + rows if not isinstance(r, str)]
    widths = [max(len(r[j]) for r in table) for j in range(len(align))]

    def line(cells):
        out = [c.ljust(w) if a == "l" else c.rjust(w) for c, w, a in zip(cells, widths, align)]
        return (" " * gap).join(out).rstrip()

    head = [line(h) for h in header]
    rule = "-" * (sum(widths) + gap * (len(widths) - 1))
    return head + [rule] + [r if isinstance(r, str) else line(r) for r in rows]
