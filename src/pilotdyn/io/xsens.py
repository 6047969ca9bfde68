"""Reader and writer of Xsens MT Manager text exports.

MT Manager (4.x and 2022) exports one text file per sensor: a few ``//`` header lines,
one line of column names, then one line per sample. :func:`read_xsens` reads every
variant met in practice (tab, comma, semicolon or whitespace separated columns, empty
columns, ``NaN`` values, orientation as quaternion, rotation matrix, Euler angles or
absent) into an :class:`XsensRecord`; :func:`write_xsens` writes a record back in the
MT Manager 2022 layout.

Conventions (see ``docs/xsens.md`` and ``docs/conventions.md``): arrays are samples x
components, SI units (s, m/s^2, rad/s), vectors in the sensor's own axes S, orientation
a unit quaternion ``(w, x, y, z)`` that maps sensor axes to the Xsens global frame G,
``x_G = R_GS x_S``, whose definition (ENU, NED, NWU) the file header states.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from ..errors import XsensFormatError
from .files import atomic_path

__all__ = ["XsensRecord", "XsensWarning", "read_xsens", "write_xsens"]

#: SampleTimeFine counts ticks of 100 microseconds in an unsigned 32-bit integer.
SAMPLE_TIME_FINE_HZ = 10_000.0
SAMPLE_TIME_FINE_WRAP = 2**32
#: PacketCounter is an unsigned 16-bit integer.
PACKET_COUNTER_WRAP = 2**16

#: Largest angle (rad) by which two orientation forms of the same row may differ.
ORIENTATION_AGREEMENT_RAD = 1e-3
#: Largest departure from orthonormality (or unit norm) accepted before normalising.
ROTATION_TOLERANCE = 1e-2

_VEC = ("X", "Y", "Z")
_ACC = tuple(f"Acc_{a}" for a in _VEC)
_GYR = tuple(f"Gyr_{a}" for a in _VEC)
_MAG = tuple(f"Mag_{a}" for a in _VEC)
_QUAT = tuple(f"Quat_q{i}" for i in range(4))
_EULER = ("Roll", "Pitch", "Yaw")
# Mat[i][j] is row i, column j of R_GS; MT Manager lists it column by column.
_MAT = tuple(f"Mat[{i}][{j}]" for j in (1, 2, 3) for i in (1, 2, 3))
_COUNTER = "PacketCounter"
_STF = "SampleTimeFine"

_GROUPS = {"acc": _ACC, "gyr": _GYR, "mag": _MAG, "quat": _QUAT, "mat": _MAT, "euler": _EULER}
_GROUP_OF = {name: g for g, names in _GROUPS.items() for name in names}

_UNIT_SUFFIX = re.compile(r"^(?P<base>.+?)\s*[(\[](?P<unit>[^()\[\]]*[A-Za-z°/][^()\[\]]*)[)\]]$")
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_DEVICE_ID_IN_NAME = re.compile(r"_([0-9A-Fa-f]{8})$")
_GYRO_WORDS = re.compile(r"gyr|rate\s*of\s*turn|angular\s*velocity", re.IGNORECASE)
_DEG_PER_S = re.compile(r"deg(?:rees?)?\s*/\s*s|deg/sec|\bdps\b|°\s*/\s*s", re.IGNORECASE)


class XsensWarning(UserWarning):
    """An Xsens export is readable but something in it looks wrong (e.g. disagreeing
    orientation forms, time not strictly increasing)."""


_ARRAY_FIELDS = ("time", "packet_counter", "specific_force", "angular_velocity",
                 "magnetic_field", "orientation", "nan_rows")


@dataclass(frozen=True, eq=False)
class XsensRecord:
    """Contents of one Xsens MT Manager text export (one sensor).

    All arrays are read-only, have ``n_samples`` rows (one per data line, in file
    order) and are ``float64`` unless stated otherwise. Channels absent from the file
    are ``None``. Conventions: ``docs/xsens.md``.

    Attributes
    ----------
    time : ndarray of shape (n_samples,) or None
        s, time since the first row (``time[0] == 0``). From ``SampleTimeFine`` (100 us
        ticks, unsigned 32-bit, wrap-around unwrapped) when that column is filled on
        every row; otherwise from ``PacketCounter`` (unsigned 16-bit, wrap-around
        unwrapped, gaps kept as gaps) divided by ``update_rate_hz``. ``None`` when the
        file has no usable SampleTimeFine and no update rate is known (pass
        ``update_rate_hz=`` to :func:`read_xsens`).
    packet_counter : ndarray of shape (n_samples,), int64, or None
        Packet counter as written in the file (0..65535, not unwrapped).
    specific_force : ndarray of shape (n_samples, 3) or None
        m/s^2, sensor axes: accelerometer ``Acc_X..Z`` (a - g, reads +9.81 along the
        up-pointing axis at rest).
    angular_velocity : ndarray of shape (n_samples, 3) or None
        rad/s, sensor axes: gyroscope ``Gyr_X..Z`` (converted from deg/s when the
        header or column name says deg/s).
    magnetic_field : ndarray of shape (n_samples, 3) or None
        Sensor axes, in the file's unit (Xsens: arbitrary units, normalised to the
        local field magnitude at calibration, so about 1).
    orientation : ndarray of shape (n_samples, 4) or None
        Unit quaternion ``(w, x, y, z)``, sensor to global (``x_G = R(q) x_S``),
        normalised and sign-continuous (each valid row has a non-negative dot product
        with the previous valid row). From ``Quat_q0..q3`` (first valid row keeps the
        sign it has in the file), else from ``Mat[i][j]`` (``Mat[i][j]`` is row i,
        column j of R_GS), else from ``Roll, Pitch, Yaw`` (deg, R_GS = Rz(yaw) Ry(pitch)
        Rx(roll)); for the last two the first valid row has ``w >= 0``. NaN rows stay
        NaN.
    update_rate_hz : float or None
        Hz, from the header line ``Update Rate`` (or the ``update_rate_hz`` argument).
    device_id : str or None
        From the header line ``DeviceId``, else the 8 hexadecimal digits that end the
        MT Manager file name (``..._00B42D4B.txt``).
    coordinate_system : str or None
        Global frame G named by the header line ``Coordinate system`` (``'ENU'``,
        ``'NED'``, ``'NWU'``); ``None`` when the header does not say.
    source_path : pathlib.Path or None
        File the record was read from.
    header : tuple of str
        The ``//`` lines of the file, verbatim (without line ends).
    nan_rows : ndarray of shape (n_samples,), bool
        True on rows where a used column (see ``columns_used``) is empty, NaN or
        infinite.
    columns : tuple of str
        Column names of the file, in order.
    columns_used : tuple of str
        Columns the record's arrays were built from.
    time_source : {'SampleTimeFine', 'PacketCounter'} or None
        Column ``time`` was built from.
    orientation_source : {'Quat', 'Mat', 'Euler'} or None
        Columns ``orientation`` was built from.
    """

    time: np.ndarray | None
    packet_counter: np.ndarray | None
    specific_force: np.ndarray | None
    angular_velocity: np.ndarray | None
    magnetic_field: np.ndarray | None
    orientation: np.ndarray | None
    update_rate_hz: float | None = None
    device_id: str | None = None
    coordinate_system: str | None = None
    source_path: Path | None = None
    header: tuple[str, ...] = ()
    nan_rows: np.ndarray | None = None
    columns: tuple[str, ...] = ()
    columns_used: tuple[str, ...] = ()
    time_source: str | None = None
    orientation_source: str | None = None

    def __post_init__(self):
        for name in _ARRAY_FIELDS:
            value = getattr(self, name)
            if value is not None:
                value = np.array(value, copy=True)
                value.setflags(write=False)
                object.__setattr__(self, name, value)
        if self.nan_rows is None:
            mask = np.zeros(self.n_samples, dtype=bool)
            mask.setflags(write=False)
            object.__setattr__(self, "nan_rows", mask)

    @property
    def n_samples(self) -> int:
        """Number of rows (samples)."""
        for name in _ARRAY_FIELDS:
            value = getattr(self, name)
            if value is not None:
                return int(value.shape[0])
        return 0

    def __repr__(self) -> str:
        present = [f.name for f in fields(self) if f.name in _ARRAY_FIELDS
                   and getattr(self, f.name) is not None]
        return (f"XsensRecord(n_samples={self.n_samples}, channels={present}, "
                f"update_rate_hz={self.update_rate_hz}, device_id={self.device_id!r}, "
                f"coordinate_system={self.coordinate_system!r}, source_path={self.source_path!r})")


# --------------------------------------------------------------------------- reading

def _where(path: Path) -> str:
    return f"Xsens file '{path}'"


def _detect_separator(line: str) -> str | None:
    """Separator of the column-name line: tab, semicolon, comma, else whitespace (None)."""
    for sep in ("\t", ";", ","):
        if sep in line:
            return sep
    return None


def _split(line: str, sep: str | None) -> list[str]:
    if sep is None:
        return line.split()
    return [f.strip() for f in line.split(sep)]


def _split_blank_rows(name_line: str, data: list[str], n_cols: int) -> list[list[str]]:
    """Fields of blank-separated data lines, keeping empty columns.

    MT Manager's space-separated export (``MAT_SPACE``) writes one blank between fields
    and nothing for an empty field, so ``51400      0.074`` is the counter, five empty
    columns and ``Acc_X``: collapsing the runs of blanks would lose the empty columns. Per
    line: the single-blank split when it gives ``n_cols`` fields (one trailing blank
    tolerated), else the collapsed split when that gives ``n_cols`` (aligned columns padded
    with blanks, no empty field), else each token is given to the column of the
    column-name line whose text it overlaps (fixed-width layout); a line that fits none
    keeps its collapsed split and is reported by the field-count check.
    """
    spans = [(m.start(), m.end()) for m in re.finditer(r"\S+", name_line)]
    rows = []
    for line in data:
        body = line.rstrip(" \r")
        single = body.split(" ")
        if len(single) == n_cols:
            rows.append(single)
            continue
        collapsed = body.split()
        if len(collapsed) == n_cols or len(spans) != n_cols:
            rows.append(collapsed)
            continue
        fields = [""] * n_cols
        placed = True
        for m in re.finditer(r"\S+", body):
            a, b = m.start(), m.end()
            overlap = [min(b, e) - max(a, s0) for s0, e in spans]
            j = int(np.argmax(overlap))
            if overlap[j] <= 0 or fields[j]:
                placed = False
                break
            fields[j] = m.group()
        rows.append(fields if placed else collapsed)
    return rows


def _parse_header(lines: list[str]) -> dict[str, str]:
    """``// Key: value`` lines -> {normalised key: value}; keys lower case, no blanks."""
    info = {}
    for line in lines:
        body = line.lstrip().lstrip("/").strip()
        key, colon, value = body.partition(":")
        if colon:
            info.setdefault(re.sub(r"\s+", "", key).lower(), value.strip())
    return info


def _parse_float_block(path, texts, names, row_lines):
    """Strings (n, k) -> float array (n, k); empty -> NaN. Raises on non-numbers."""
    block = np.char.strip(texts)
    empty = block == ""
    filled = np.where(empty, "nan", block)
    try:
        if np.any(np.char.find(filled, "_") >= 0):
            raise ValueError
        return filled.astype(np.float64)
    except ValueError:
        for i, row in enumerate(filled):
            for j, text in enumerate(row):
                try:
                    if "_" in text:
                        raise ValueError
                    float(text)
                except ValueError:
                    raise XsensFormatError(
                        f"{_where(path)} line {row_lines[i]}, column {names[j]}: "
                        f"{str(texts[i, j]).strip()!r} is not a number.") from None
        raise  # pragma: no cover - numpy and float() disagree


def _unwrap(values: np.ndarray, modulus: int) -> np.ndarray:
    """Cumulative steps of a wrapping unsigned counter, starting at 0 (int64)."""
    steps = np.mod(np.diff(values.astype(np.int64)), modulus)
    return np.concatenate(([0], np.cumsum(steps)))


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) -> quaternions (n, 4) w, x, y, z (Shepperd)."""
    n = R.shape[0]
    q = np.empty((n, 4))
    tr = np.trace(R, axis1=1, axis2=2)
    diag = np.stack([R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    choice = np.argmax(np.column_stack([tr, diag]), axis=1)
    for c in range(4):
        k = choice == c
        if not np.any(k):
            continue
        M = R[k]
        if c == 0:
            s = 2.0 * np.sqrt(1.0 + tr[k])
            q[k] = np.column_stack([0.25 * s, (M[:, 2, 1] - M[:, 1, 2]) / s,
                                    (M[:, 0, 2] - M[:, 2, 0]) / s, (M[:, 1, 0] - M[:, 0, 1]) / s])
        elif c == 1:
            s = 2.0 * np.sqrt(1.0 + M[:, 0, 0] - M[:, 1, 1] - M[:, 2, 2])
            q[k] = np.column_stack([(M[:, 2, 1] - M[:, 1, 2]) / s, 0.25 * s,
                                    (M[:, 0, 1] + M[:, 1, 0]) / s, (M[:, 0, 2] + M[:, 2, 0]) / s])
        elif c == 2:
            s = 2.0 * np.sqrt(1.0 + M[:, 1, 1] - M[:, 0, 0] - M[:, 2, 2])
            q[k] = np.column_stack([(M[:, 0, 2] - M[:, 2, 0]) / s, (M[:, 0, 1] + M[:, 1, 0]) / s,
                                    0.25 * s, (M[:, 1, 2] + M[:, 2, 1]) / s])
        else:
            s = 2.0 * np.sqrt(1.0 + M[:, 2, 2] - M[:, 0, 0] - M[:, 1, 1])
            q[k] = np.column_stack([(M[:, 1, 0] - M[:, 0, 1]) / s, (M[:, 0, 2] + M[:, 2, 0]) / s,
                                    (M[:, 1, 2] + M[:, 2, 1]) / s, 0.25 * s])
    return q


def _quat_from_euler_deg(rpy: np.ndarray) -> np.ndarray:
    """Xsens Euler angles (n, 3) roll, pitch, yaw in deg -> quaternions (n, 4).

    R_GS = Rz(yaw) Ry(pitch) Rx(roll), i.e. q = qz(yaw) * qy(pitch) * qx(roll).
    """
    half = np.radians(rpy) / 2.0
    cr, cp, cy = np.cos(half).T
    sr, sp, sy = np.sin(half).T
    return np.column_stack([cy * cp * cr + sy * sp * sr,
                            cy * cp * sr - sy * sp * cr,
                            cy * sp * cr + sy * cp * sr,
                            sy * cp * cr - cy * sp * sr])


def _sign_continuous(q: np.ndarray, valid: np.ndarray, first_w_positive: bool) -> np.ndarray:
    """Flip quaternions so that consecutive valid rows have a non-negative dot product."""
    q = q.copy()
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return q
    qv = q[idx]
    dots = np.einsum("ij,ij->i", qv[1:], qv[:-1])
    flips = np.cumprod(np.concatenate(([1.0], np.where(dots < 0.0, -1.0, 1.0))))
    if first_w_positive and qv[0, 0] < 0.0:
        flips = -flips
    q[idx] = qv * flips[:, None]
    return q


def _angle_between(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between unit quaternions row by row."""
    d = np.abs(np.einsum("ij,ij->i", q1, q2))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


#: Largest relative difference between a declared update rate and SampleTimeFine's.
RATE_TOLERANCE = 0.01


def _check_rate_against_stf(where, time, counter, rate, from_argument):
    """Raise when the declared update rate disagrees with the file's SampleTimeFine."""
    if counter is not None:
        packets = _unwrap(counter, PACKET_COUNTER_WRAP)
        span = packets[-1] - packets[0]
    else:
        span = time.size - 1
    if span <= 0 or time[-1] <= 0:
        return
    measured = span / time[-1]
    if abs(measured - rate) > RATE_TOLERANCE * rate:
        said = "the update_rate_hz given" if from_argument else "its header's Update Rate"
        raise XsensFormatError(
            f"{where}: {said} is {rate:g} Hz but its SampleTimeFine column advances "
            f"{time[-1]:.6g} s over {span} packets ({measured:.4g} Hz); correct the "
            f"declared rate.")


def read_xsens(path, *, update_rate_hz: float | None = None,
               gyro_unit: str | None = None) -> XsensRecord:
    """Read an Xsens MT Manager text export (4.x or 2022 layout).

    Parameters
    ----------
    path : str or os.PathLike
        The export (``.txt``), one sensor per file.
    update_rate_hz : float, optional
        Hz. Used to build ``time`` from ``PacketCounter`` when the header gives no
        ``Update Rate``; overrides the header's value when given.
    gyro_unit : {'rad/s', 'deg/s'}, optional
        Unit of the ``Gyr_*`` columns. Default: deg/s when a header line about the
        gyroscope / rate of turn or the column name says deg/s, else rad/s (the
        MT Manager default).

    Returns
    -------
    XsensRecord
        Arrays of shape (n_samples, ...) in SI units, sensor axes; see
        :class:`XsensRecord`.

    Raises
    ------
    XsensFormatError
        One sentence naming the file and the line (1-based) or column at fault: the
        file cannot be read or is empty, has no data rows, a data line has fewer (or
        more) fields than the column header, a field is text where a number is
        expected, a required column is missing (``PacketCounter`` or
        ``SampleTimeFine``; ``Acc_*`` or ``Gyr_*``; any member of a partial group), a
        packet counter value is missing, an orientation is not a rotation, or the
        declared update rate (header or argument) disagrees by more than
        ``RATE_TOLERANCE`` with the rate the ``SampleTimeFine`` column shows.

    Warns
    -----
    XsensWarning
        When two orientation forms of the file disagree by more than
        ``ORIENTATION_AGREEMENT_RAD`` on some row, or ``time`` is not strictly
        increasing.

    Notes
    -----
    ``time`` comes from ``SampleTimeFine`` when it is filled on every row, else from
    ``PacketCounter`` and the update rate; it starts at 0 on the first row. Columns
    the reader does not use (date and UTC fields, free acceleration, ...) are ignored
    and never parsed.

    The steps, each a function of this module: :func:`_read_lines`, :func:`_sections`
    (header, column names, data lines), :func:`_column_names`, :func:`_present_groups`,
    :func:`_data_fields`, :func:`_parse_columns`, :func:`_header_values`,
    :func:`_packet_counter`, :func:`_time_base`, :func:`_vectors`,
    :func:`_orientation_forms` and :func:`_orientation`.
    """
    path = Path(path)
    where = _where(path)
    lines = _read_lines(path)
    header, col_line_no, data_no, data = _sections(lines, where)
    name_line = lines[col_line_no - 1]
    sep, names, units = _column_names(name_line, where, col_line_no)
    col = {name: j for j, name in enumerate(names) if name}
    present = _present_groups(col, where, col_line_no, bool(data))
    rows = _data_fields(name_line, data, sep, len(names), data_no, where, col_line_no)
    n = len(rows)
    row_lines = np.asarray(data_no)
    block, texts, wanted = _parse_columns(path, rows, col, present, row_lines)
    rate, device_id, coordinate_system = _header_values(header, path, update_rate_hz, where)

    # used columns: (names, array or None); an array's non-finite rows are nan_rows
    uses: list[tuple[tuple[str, ...], np.ndarray | None]] = []
    counter = _packet_counter(block, texts, wanted, row_lines, where)
    if counter is not None:
        uses.append(((_COUNTER,), None))
    time, time_source, time_use = _time_base(block, counter, rate, n, where, update_rate_hz is not None)
    uses += time_use
    specific_force, angular_velocity, magnetic_field, vector_uses = _vectors(block, present, header,
                                                                             units, gyro_unit, where)
    uses += vector_uses
    forms = _orientation_forms(block, present, n, row_lines, where)
    orientation, orientation_source, orientation_use = _orientation(forms, row_lines, where)
    uses += orientation_use

    nan_rows = np.zeros(n, dtype=bool)
    for _, arr in uses:
        if arr is not None:
            nan_rows |= ~np.all(np.isfinite(arr.reshape(n, -1)), axis=1)
    return XsensRecord(
        time=time, packet_counter=counter, specific_force=specific_force,
        angular_velocity=angular_velocity, magnetic_field=magnetic_field,
        orientation=orientation, update_rate_hz=rate, device_id=device_id,
        coordinate_system=coordinate_system, source_path=path, header=tuple(header),
        nan_rows=nan_rows, columns=tuple(names), columns_used=tuple(c for cols, _ in uses for c in cols),
        time_source=time_source, orientation_source=orientation_source)


def _read_lines(path: Path) -> list[str]:
    """The file's lines, decoded (UTF-8, a byte-order mark dropped), without line ends."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise XsensFormatError(f"{_where(path)} cannot be read ({exc.strerror or exc}).") from None
    lines = raw.decode("utf-8-sig", errors="replace").split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    return [ln[:-1] if ln.endswith("\r") else ln for ln in lines]


def _sections(lines: list[str], where: str) -> tuple[list[str], int, list[int], list[str]]:
    """The ``//`` header lines, the column-name line's number, the data lines and their numbers.

    Blank lines are skipped; the first other line after the header holds the column names.
    Raises when there is no column-name line.
    """
    header: list[str] = []
    col_line_no = None
    data_no: list[int] = []
    data: list[str] = []
    for no, line in enumerate(lines, start=1):
        if line.lstrip().startswith("//"):
            header.append(line)
        elif line.strip(" \r") == "":
            continue
        elif col_line_no is None:
            col_line_no = no
        else:
            data_no.append(no)
            data.append(line)
    if col_line_no is None:
        if not header:
            raise XsensFormatError(f"{where} is empty: line 1 should hold the column names.")
        raise XsensFormatError(f"{where} has no column-name line after its header "
                               f"(line {len(lines) + 1}).")
    return header, col_line_no, data_no, data


def _column_names(line: str, where: str, line_no: int) -> tuple[str | None, list[str], dict]:
    """Separator, column names (unit suffixes such as ``Gyr_X (deg/s)`` removed) and units.

    Raises when a name appears twice.
    """
    sep = _detect_separator(line)
    raw_names = _split(line.strip(" \r"), sep)
    # a trailing separator on the column line gives one empty name: drop it
    if len(raw_names) > 1 and raw_names[-1] == "":
        raw_names.pop()
    names, units = [], {}
    for name in raw_names:
        m = _UNIT_SUFFIX.match(name)
        if m and m.group("base") in _GROUP_OF:
            name = m.group("base")
            units[name] = m.group("unit").strip()
        names.append(name)
    seen = set()
    for name in names:
        if name and name in seen:
            raise XsensFormatError(f"{where} line {line_no}: column {name} appears twice.")
        seen.add(name)
    return sep, names, units


def _present_groups(col: dict, where: str, line_no: int, has_data: bool) -> dict[str, bool]:
    """Which column groups (``acc``, ``gyr``, ``mag``, ``quat``, ``mat``, ``euler``) the file has.

    Raises when the file cannot be timed (no ``PacketCounter`` and no ``SampleTimeFine``), a
    group is partial, there is no sensor or orientation group, or there is no data line.
    """
    if _COUNTER not in col and _STF not in col:
        raise XsensFormatError(
            f"{where} has no {_COUNTER} or {_STF} column in its column names (line "
            f"{line_no}), so its samples cannot be timed.")
    present = {}
    for group, members in _GROUPS.items():
        have = [m for m in members if m in col]
        if have and len(have) < len(members):
            missing = next(m for m in members if m not in col)
            raise XsensFormatError(f"{where} has column {have[0]} but no column {missing} "
                                   f"(column names on line {line_no}).")
        present[group] = bool(have)
    if not any(present[g] for g in ("acc", "gyr", "quat", "mat", "euler")):
        raise XsensFormatError(f"{where} has no Acc_X..Z, Gyr_X..Z or orientation (Quat_q0..q3, "
                               f"Mat[i][j], Roll/Pitch/Yaw) columns (column names on line "
                               f"{line_no}).")
    if not has_data:
        raise XsensFormatError(f"{where} has no data rows after its column names on line "
                               f"{line_no}.")
    return present


def _data_fields(name_line: str, data: list[str], sep: str | None, n_cols: int, data_no: list[int],
                 where: str, line_no: int) -> list[list[str]]:
    """The fields of every data line; raises on a line with fewer or more than ``n_cols``.

    A trailing separator (one empty last field) is tolerated; a blank-separated file is split
    by :func:`_split_blank_rows`.
    """
    if sep is None:
        rows = _split_blank_rows(name_line, data, n_cols)
    else:
        rows = [_split(line, sep) for line in data]
        # a trailing separator adds one empty field: tolerate it
        for r in rows:
            if len(r) == n_cols + 1 and r[-1] == "":
                r.pop()
    lengths = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    bad = np.flatnonzero(lengths != n_cols)
    if bad.size:
        i = int(bad[0])
        relation = "fewer" if lengths[i] < n_cols else "more"
        raise XsensFormatError(
            f"{where} line {data_no[i]} has {lengths[i]} fields, {relation} than the "
            f"{n_cols} column names on line {line_no}.")
    return rows


def _parse_columns(path: Path, rows, col: dict, present: dict, row_lines: np.ndarray):
    """The used columns as floats: ``{name: (n,)}``, their texts (n, k) and names (k).

    Only the counter, SampleTimeFine and the present groups are parsed (empty -> NaN).
    """
    wanted = [name for name in (_COUNTER, _STF) if name in col]
    for group, members in _GROUPS.items():
        if present[group]:
            wanted.extend(members)
    idx = [col[name] for name in wanted]
    n = len(rows)
    texts = np.array([[r[j] for j in idx] for r in rows], dtype=str).reshape(n, len(idx))
    values = _parse_float_block(path, texts, wanted, row_lines)
    return {name: values[:, k] for k, name in enumerate(wanted)}, texts, wanted


def _header_values(header: list[str], path: Path, update_rate_hz, where: str):
    """Update rate (Hz; the argument wins over the header), device id and global frame.

    The device id comes from the header, else from the ``_XXXXXXXX`` that ends the file name.
    """
    info = _parse_header(header)
    rate = None
    if "updaterate" in info:
        m = _NUMBER.search(info["updaterate"])
        if m and float(m.group()) > 0:
            rate = float(m.group())
    if update_rate_hz is not None:
        update_rate_hz = float(update_rate_hz)
        if not (math.isfinite(update_rate_hz) and update_rate_hz > 0):
            raise XsensFormatError(f"update_rate_hz for {where} must be a positive number, "
                                   f"got {update_rate_hz}.")
        rate = update_rate_hz
    device_id = info.get("deviceid") or None
    if device_id is None:
        m = _DEVICE_ID_IN_NAME.search(path.stem)
        device_id = m.group(1).upper() if m else None
    coordinate_system = info.get("coordinatesystem") or None
    if coordinate_system is not None:
        coordinate_system = coordinate_system.split()[0].upper()
    return rate, device_id, coordinate_system


def _packet_counter(block: dict, texts, wanted: list, row_lines, where: str) -> np.ndarray | None:
    """``PacketCounter`` as int64 (None without the column); raises on a value that is not one."""
    if _COUNTER not in block:
        return None
    c = block[_COUNTER]
    badc = ~np.isfinite(c) | (c != np.round(c)) | (c < 0)
    if np.any(badc):
        i = int(np.flatnonzero(badc)[0])
        raise XsensFormatError(
            f"{where} line {row_lines[i]}, column {_COUNTER}: "
            f"{texts[i, wanted.index(_COUNTER)].strip()!r} is not a packet counter "
            f"(a non-negative integer).")
    return c.astype(np.int64)


def _time_base(block: dict, counter, rate, n: int, where: str, rate_given: bool):
    """``time`` (s from the first row), its source and the columns it uses.

    SampleTimeFine when filled on every row, else counter / rate, else the rows that have a
    SampleTimeFine (others NaN); None when the file cannot be timed without a rate. Raises
    when the declared rate disagrees with SampleTimeFine; warns when time is not increasing.
    """
    time = None
    time_source = None
    uses = []
    stf = block.get(_STF)
    stf_ok = stf is not None and np.all(np.isfinite(stf))
    if stf_ok:
        time = _unwrap(np.round(stf).astype(np.int64), SAMPLE_TIME_FINE_WRAP) / SAMPLE_TIME_FINE_HZ
        time_source = _STF
        uses.append(((_STF,), None))
    elif counter is not None and rate is not None:
        time = _unwrap(counter, PACKET_COUNTER_WRAP) / rate
        time_source = _COUNTER
    elif stf is not None and np.any(np.isfinite(stf)):
        finite = np.isfinite(stf)
        time = np.full(n, np.nan)
        time[finite] = _unwrap(np.round(stf[finite]).astype(np.int64),
                               SAMPLE_TIME_FINE_WRAP) / SAMPLE_TIME_FINE_HZ
        time_source = _STF
        uses.append(((_STF,), stf))
    elif counter is None:
        raise XsensFormatError(
            f"{where} has no {_COUNTER} column and its {_STF} column is empty on every "
            f"row, so its samples cannot be timed.")
    if stf_ok and rate is not None and n >= 2:
        _check_rate_against_stf(where, time, counter, rate, rate_given)
    if time is not None:
        steps = np.diff(time[np.isfinite(time)])
        if np.any(steps <= 0):
            warnings.warn(f"{where}: time is not strictly increasing (repeated or reset "
                          f"{time_source}).", XsensWarning, stacklevel=3)
    return time, time_source, uses


def _group_values(block: dict, group: str) -> np.ndarray:
    """The columns of one group side by side, (n, k)."""
    return np.column_stack([block[m] for m in _GROUPS[group]])


def _vectors(block: dict, present: dict, header: list, units: dict, gyro_unit, where: str):
    """Specific force (m/s^2), angular velocity (rad/s) and magnetic field, and the columns used.

    The gyroscope's unit, unless given, is deg/s when a header line about it or a column's
    unit says so, else rad/s.
    """
    specific_force = angular_velocity = magnetic_field = None
    uses = []
    if present["acc"]:
        specific_force = _group_values(block, "acc")
        uses.append((_ACC, specific_force))
    if present["gyr"]:
        angular_velocity = _group_values(block, "gyr")
        uses.append((_GYR, angular_velocity))
        if gyro_unit is None:
            gyro_unit = "rad/s"
            if any(_GYRO_WORDS.search(h) and _DEG_PER_S.search(h) for h in header) or any(
                    _DEG_PER_S.search(units.get(m, "")) or "deg" in units.get(m, "").lower()
                    for m in _GYR):
                gyro_unit = "deg/s"
        if gyro_unit not in ("rad/s", "deg/s"):
            raise XsensFormatError(f"gyro_unit for {where} must be 'rad/s' or 'deg/s', "
                                   f"got {gyro_unit!r}.")
        if gyro_unit == "deg/s":
            angular_velocity = np.radians(angular_velocity)
    if present["mag"]:
        magnetic_field = _group_values(block, "mag")
        uses.append((_MAG, magnetic_field))
    return specific_force, angular_velocity, magnetic_field, uses


def _orientation_forms(block: dict, present: dict, n: int, row_lines, where: str) -> dict:
    """Every orientation form of the file as quaternions: ``{'Quat'|'Mat'|'Euler': (q, valid,
    first_w_positive, columns)}``, in that order; raises on a row that is not a rotation."""
    forms = {}
    if present["quat"]:
        q = _group_values(block, "quat")
        norm = np.linalg.norm(q, axis=1)
        ok = np.isfinite(norm)
        badq = ok & (np.abs(norm - 1.0) > ROTATION_TOLERANCE)
        if np.any(badq):
            i = int(np.flatnonzero(badq)[0])
            raise XsensFormatError(f"{where} line {row_lines[i]}: Quat_q0..q3 has norm "
                                   f"{norm[i]:.6g}, not a unit quaternion.")
        forms["Quat"] = (q / norm[:, None], ok, False, _QUAT)
    if present["mat"]:
        M = _group_values(block, "mat").reshape(n, 3, 3).transpose(0, 2, 1)  # columns listed first
        ok = np.all(np.isfinite(M.reshape(n, 9)), axis=1)
        q = np.full((n, 4), np.nan)
        if np.any(ok):
            Mv = M[ok]
            err = np.abs(np.einsum("nki,nkj->nij", Mv, Mv) - np.eye(3)).max(axis=(1, 2))
            det = np.linalg.det(Mv)
            badm = (err > ROTATION_TOLERANCE) | (det <= 0)
            if np.any(badm):
                i = int(np.flatnonzero(ok)[np.flatnonzero(badm)[0]])
                raise XsensFormatError(f"{where} line {row_lines[i]}: Mat[1][1]..Mat[3][3] is "
                                       f"not a rotation matrix.")
            qv = _quat_from_matrix(Mv)
            q[ok] = qv / np.linalg.norm(qv, axis=1)[:, None]
        forms["Mat"] = (q, ok, True, _MAT)
    if present["euler"]:
        e = _group_values(block, "euler")
        ok = np.all(np.isfinite(e), axis=1)
        q = np.full((n, 4), np.nan)
        q[ok] = _quat_from_euler_deg(e[ok])
        forms["Euler"] = (q, ok, True, _EULER)
    return forms


def _orientation(forms: dict, row_lines, where: str):
    """The first form (Quat, else Mat, else Euler), sign-continuous, its name and columns used.

    Warns when another form disagrees with it by more than ``ORIENTATION_AGREEMENT_RAD``.
    """
    if not forms:
        return None, None, []
    orientation_source = next(iter(forms))
    q, ok, first_w_positive, members = forms[orientation_source]
    orientation = _sign_continuous(q, ok, first_w_positive)
    for other, (q2, ok2, _, _) in list(forms.items())[1:]:
        both = ok & ok2
        if np.any(both):
            angle = _angle_between(orientation[both], q2[both])
            if angle.max() > ORIENTATION_AGREEMENT_RAD:
                i = int(np.flatnonzero(both)[np.argmax(angle)])
                warnings.warn(
                    f"{where}: orientation from {other} differs from {orientation_source} "
                    f"by up to {angle.max():.3g} rad (line {row_lines[i]}); "
                    f"{orientation_source} is used.", XsensWarning, stacklevel=3)
    return orientation, orientation_source, [(members, q)]


# --------------------------------------------------------------------------- writing

_RECORD_KEYS = ("time", "packet_counter", "specific_force", "angular_velocity",
                "magnetic_field", "orientation")


def _as_channel(data, name, n, width, where):
    value = data.get(name)
    if value is None:
        return None
    arr = np.asarray(value, dtype=np.float64)
    expected = (n,) if width is None else (n, width)
    if arr.shape != expected:
        raise ValueError(f"{where}: {name} must have shape {expected}, got {arr.shape}.")
    return arr


#: Header and empty columns of an MT Manager 4.x export (the MTx/Xbus generation), as in
#: OpenSim's MT_012005D6_031-000_00B421AF.txt.
_MT4_HEADER = ("// Start Time: Unknown", "// Update Rate: {rate}Hz",
               "// Filter Profile: human (46.1)", "// Option Flags: AHS Disabled ICC Disabled ",
               "// Firmware Version: 4.0.2")
_MT4_EMPTY = ("SampleTimeFine", "Year", "Month", "Day", "Second", "UTC_Nano", "UTC_Year",
              "UTC_Month", "UTC_Day", "UTC_Hour", "UTC_Minute", "UTC_Second", "UTC_Valid")


def _matrix_columns(quat: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4) w, x, y, z -> the nine Mat columns in MT Manager's order (n, 9)."""
    w, x, y, z = quat.T
    R = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)
    return R.transpose(0, 2, 1).reshape(-1, 9)  # Mat[1][1], Mat[2][1], Mat[3][1], Mat[1][2], ...


def write_xsens(path, data, *, update_rate_hz: float | None = None,
                device_id: str | None = None, coordinate_system: str | None = None,
                decimals: int = 6, layout: str = "mt2022") -> Path:
    """Write an export in the MT Manager 2022 text layout, atomically.

    The file has ``//`` header lines (device id, update rate, coordinate system), then
    tab-separated columns ``PacketCounter``, ``SampleTimeFine`` (when a time is given),
    ``Acc_X..Z``, ``Gyr_X..Z``, ``Mag_X..Z``, ``Quat_q0..q3`` (those present). It is
    written to a temporary file in the same folder, then moved over ``path``
    (:func:`pilotdyn.io.files.atomic_path`), so a reader never sees a partial file; the
    file gets the usual mode (0666 less the umask), not the temporary file's 0600.

    Parameters
    ----------
    path : str or os.PathLike
        File to write.
    data : XsensRecord or mapping
        A record, or a mapping with some of the keys ``time`` (n,) s, ``packet_counter``
        (n,) int, ``specific_force`` (n, 3) m/s^2 sensor axes, ``angular_velocity``
        (n, 3) rad/s sensor axes, ``magnetic_field`` (n, 3) a.u. sensor axes,
        ``orientation`` (n, 4) unit quaternion w, x, y, z sensor to global. At least
        one of ``specific_force``, ``angular_velocity`` and ``orientation`` is required
        (MT Manager can export orientation alone). NaN values are
        written as ``NaN``.
    update_rate_hz, device_id, coordinate_system : optional
        Header values; default: those of the record (if ``data`` is a record).
    decimals : int, default 6
        Decimals of the float columns (MT Manager writes 6).
    layout : {'mt2022', 'mt4'}
        ``'mt2022'``: the layout above. ``'mt4'``: an MT Manager 4.x export as the MTx /
        Xbus generation wrote it (header ``Start Time``, ``Update Rate``, ``Filter
        Profile``, ``Option Flags``, ``Firmware Version``, no coordinate system line; the
        empty ``SampleTimeFine``, date and ``UTC_*`` columns; orientation as ``Mat[i][j]``):
        its time comes from ``PacketCounter`` and the rate, so a lost packet is a counter
        jump. Needs ``update_rate_hz``.

    Returns
    -------
    pathlib.Path
        The written file.

    Notes
    -----
    Round trip: ``read_xsens`` gives back the arrays to ``0.5 * 10**-decimals``
    (quaternions then renormalised), ``time - time[0]`` to the 100 us SampleTimeFine
    tick (exact for times on multiples of the tick), and the header values.
    ``SampleTimeFine`` is written as ``round(time * 10000) mod 2**32``. Without
    ``packet_counter`` the rows are counted from 0 (mod 65536).
    """
    path = Path(path)
    where = f"write_xsens('{path}')"
    if isinstance(data, XsensRecord):
        record = data
        data = {k: getattr(record, k) for k in _RECORD_KEYS}
        update_rate_hz = record.update_rate_hz if update_rate_hz is None else update_rate_hz
        device_id = record.device_id if device_id is None else device_id
        coordinate_system = (record.coordinate_system if coordinate_system is None
                             else coordinate_system)
    elif not isinstance(data, Mapping):
        raise TypeError(f"{where}: data must be an XsensRecord or a mapping of arrays, "
                        f"got {type(data).__name__}.")
    ch = _checked_channels(data, decimals, where)
    if update_rate_hz is not None and not (np.isfinite(update_rate_hz) and update_rate_hz > 0):
        raise ValueError(f"{where}: update_rate_hz must be positive, got {update_rate_hz}.")
    if layout not in ("mt2022", "mt4"):
        raise ValueError(f"{where}: layout must be 'mt2022' or 'mt4', got {layout!r}.")
    if layout == "mt4":
        if update_rate_hz is None:
            raise ValueError(f"{where}: layout 'mt4' needs update_rate_hz (its time is the counter).")
        return _write_mt4(path, ch["packet_counter"], ch["specific_force"], ch["angular_velocity"],
                          ch["magnetic_field"], ch["orientation"], float(update_rate_hz), decimals)
    return _write_mt2022(path, ch, update_rate_hz, device_id, coordinate_system, decimals, where)


def _checked_channels(data: Mapping, decimals: int, where: str) -> dict:
    """The channels of ``data`` as arrays of one length ``n`` (``_RECORD_KEYS``; an absent
    one is None), the packet counter made (rows from 0) or reduced mod 65536; ValueError
    naming ``where`` for an unknown channel, a shape, a bad counter or ``decimals``."""
    unknown = set(data) - set(_RECORD_KEYS)
    if unknown:
        raise ValueError(f"{where}: unknown channel(s) {sorted(unknown)}; expected some of "
                         f"{list(_RECORD_KEYS)}.")
    lengths = {k: np.shape(v)[0] for k, v in data.items() if v is not None and np.ndim(v) > 0}
    if not lengths:
        raise ValueError(f"{where}: no channel to write.")
    n = next(iter(lengths.values()))
    if any(v != n for v in lengths.values()):
        raise ValueError(f"{where}: channels have different numbers of samples {lengths}.")
    if n == 0:
        raise ValueError(f"{where}: no samples to write.")
    if not isinstance(decimals, int) or decimals < 0:
        raise ValueError(f"{where}: decimals must be a non-negative int, got {decimals!r}.")
    ch = {"time": _as_channel(data, "time", n, None, where)}
    for name, width in (("specific_force", 3), ("angular_velocity", 3), ("magnetic_field", 3), ("orientation", 4)):
        ch[name] = _as_channel(data, name, n, width, where)
    if ch["specific_force"] is None and ch["angular_velocity"] is None and ch["orientation"] is None:
        raise ValueError(f"{where}: specific_force, angular_velocity or orientation is required.")
    counter = data.get("packet_counter")
    if counter is None:
        counter = np.arange(n, dtype=np.int64) % PACKET_COUNTER_WRAP
    else:
        counter = np.asarray(counter)
        if counter.shape != (n,) or not np.all(counter == np.round(counter)) or np.any(counter < 0):
            raise ValueError(f"{where}: packet_counter must be {n} non-negative integers.")
        counter = counter.astype(np.int64) % PACKET_COUNTER_WRAP
    ch["packet_counter"] = counter
    return ch


def _write_mt2022(path: Path, ch: dict, update_rate_hz, device_id, coordinate_system, decimals: int,
                  where: str) -> Path:
    """MT Manager 2022 text export of checked channels (see :func:`write_xsens`)."""
    time = ch["time"]
    names = [_COUNTER]
    cols = [np.char.mod("%05d", ch["packet_counter"])]
    if time is not None:
        if not np.all(np.isfinite(time)) or np.any(time < 0):
            raise ValueError(f"{where}: time must be finite and non-negative.")
        ticks = np.round(time * SAMPLE_TIME_FINE_HZ).astype(np.int64) % SAMPLE_TIME_FINE_WRAP
        names.append(_STF)
        cols.append(np.char.mod("%d", ticks))
    more_names, more_cols = _float_columns(((_ACC, ch["specific_force"]), (_GYR, ch["angular_velocity"]),
                                            (_MAG, ch["magnetic_field"]), (_QUAT, ch["orientation"])), decimals)
    names += more_names
    cols += more_cols

    header = ["// General information: ",
              "//  Written by: pilotdyn (MT Manager 2022 text layout)",
              "// Device information: "]
    if device_id is not None:
        header.append(f"//  DeviceId: {device_id}")
    header.append("// Device settings: ")
    if update_rate_hz is not None:
        header.append(f"//  Update Rate: {float(update_rate_hz)!r}Hz")
    if coordinate_system is not None:
        header.append(f"// Coordinate system: {coordinate_system}")
    table = np.column_stack(cols)
    body = "\n".join("\t".join(row) for row in table.tolist())
    text = "\n".join(header + ["\t".join(names), body]) + "\n"

    with atomic_path(path) as tmp:  # temporary beside path, usual mode (0666 & ~umask)
        tmp.write_text(text, encoding="utf-8", newline="\n")
    return path


def _float_columns(groups, decimals: int) -> tuple[list[str], list[np.ndarray]]:
    """Column names and text columns of the channel groups given (``(names, (n, k) or None)``),
    with ``decimals`` decimals and ``NaN`` where a value is not finite."""
    fmt = f"%.{decimals}f"
    names, cols = [], []
    for members, arr in groups:
        if arr is None:
            continue
        names.extend(members)
        for k in range(arr.shape[1]):
            v = arr[:, k]
            text = np.char.mod(fmt, np.where(np.isfinite(v), v, 0.0))
            cols.append(np.where(np.isfinite(v), text, "NaN"))
    return names, cols


def _write_mt4(path: Path, counter, acc, gyr, mag, quat, rate: float, decimals: int) -> Path:
    """MT Manager 4.x text export (see :func:`write_xsens`, ``layout='mt4'``)."""
    n = counter.size
    names = [_COUNTER, *_MT4_EMPTY]
    cols = [np.char.mod("%05d", counter)] + [np.full(n, "")] * len(_MT4_EMPTY)
    more_names, more_cols = _float_columns(((_ACC, acc), (_GYR, gyr), (_MAG, mag),
                                            (_MAT, None if quat is None else _matrix_columns(quat))), decimals)
    names += more_names
    cols += more_cols
    header = [h.format(rate=f"{rate:.1f}") for h in _MT4_HEADER]
    body = "\n".join("\t".join(row) for row in np.column_stack(cols).tolist())
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(header + ["\t".join(names), body]) + "\n", encoding="utf-8",
                       newline="\n")
    return path
