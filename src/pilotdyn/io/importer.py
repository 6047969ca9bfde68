"""Measured data: Xsens exports and cockpit CSV files to an experiment file (issue 7).

A measured vibration test is a few files: one Xsens MT Manager text export per arm sensor
(read by :func:`pilotdyn.io.xsens.read_xsens`), one or two CSV files of the cockpit
acquisition (seat accelerometer, collective rotation sensor) and a small metadata TOML
that says which file is which, how the sensors sit on the arm, who the subject is and what
the cockpit looks like. :func:`import_experiment` turns them into an
:class:`~pilotdyn.simulation.experiment.Experiment` with ``source = "xsens"`` that reconstruction and
identification use as they use a simulated one; ``pilotdyn import`` (:func:`pilotdyn.cli.commands.cmd_import`)
writes it with :func:`pilotdyn.io.hdf5.write_experiment`.

Steps (each documented in ``docs/import.md``):

1. **Read** every file; each channel gets its own device time (Xsens: ``SampleTimeFine``
   or ``PacketCounter`` / update rate; CSV: its ``time`` column) plus the device's
   ``time_offset`` from the metadata, which puts it on the reference (CSV) clock.
2. **Gaps**: missing samples (a time step above 1.5 nominal steps, or NaN rows) shorter
   than ``max_gap`` are bridged by the interpolation and flagged in the report; a longer
   gap is an error naming the file and line.
3. **Resample** everything onto one uniform time base over the span all devices cover:
   vectors linearly (after a zero-phase anti-alias low-pass when a device is faster than
   the target rate), orientations by spherical linear interpolation.
4. **Frames**: Xsens orientations (sensor S to Xsens global G, ENU / NWU / NED) are mapped
   to pilotdyn's world W (X forward, Y left, Z up) by ``R_WG = Rz(heading) C_NG``, with
   ``C_NG`` the fixed axis permutation from G to north-west-up and ``heading`` the compass
   heading of the cockpit's forward axis (given or estimated).
5. **Alignment**: from a static interval (detected or given) the sensor-to-segment
   mounting rotation is estimated, with the mechanism in its initial configuration; the
   report gives the estimate, its change from the metadata value and an uncertainty.
6. **Positions**: sensor and seat positions by double integration of accelerations in
   world axes, gravity removed, drift removed by a zero-phase high-pass; the method hardly
   needs them (see ``docs/import.md``), they are written so that the file is complete.

Conventions: ``docs/conventions.md`` (SI units, samples x components, quaternions w, x, y,
z, sensor to world).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.integrate import cumulative_trapezoid
from scipy.signal import butter, detrend, filtfilt
from scipy.spatial.transform import Rotation, Slerp

from ..errors import PilotdynError, XsensFormatError
from ..model.mechanism import STANDARD_GRAVITY
from ..model.sensors import (
    SEGMENTS,
    ImuChannels,
    ImuMount,
    add_imu_frames,
    quaternion_wxyz,
)
from ..simulation.experiment import Experiment
from ..toml_text import toml_tables, toml_value
from .files import read_text, read_toml
from ..schema import BOOLEAN, NUMBER, STRING, Field, Kind, Mismatch, literal_or, one_of, read_table, vector
from .xsens import read_xsens

__all__ = ["MetadataError", "MeasuredDataError", "ImportReport", "read_cockpit_csv",
           "import_experiment", "import_with_report", "global_to_world", "integrate_position",
           "metadata_inputs"]

IMUS = ("upper_arm", "forearm")

#: A step longer than this many nominal steps is a gap.
GAP_FACTOR = 1.5

#: Axis permutation from each Xsens global frame G to north-west-up N: ``x_N = C_NG x_G``.
GLOBAL_FRAMES = {
    "NWU": np.eye(3),
    "ENU": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    "NED": np.diag([1.0, -1.0, -1.0]),
}

_UNITS = {
    "time": {"s": 1.0, "ms": 1e-3},
    "acceleration": {"m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0, "g": STANDARD_GRAVITY},
    "angle": {"rad": 1.0, "deg": math.pi / 180.0, "°": math.pi / 180.0},
}
_COLUMN = re.compile(r"^\s*(?P<name>[^\[\]()]+?)\s*[\[(](?P<unit>[^\[\]()]*)[\])]\s*$")
SEAT_COLUMNS = ("seat_acc_x", "seat_acc_y", "seat_acc_z")
COLLECTIVE_COLUMN = "collective_angle"


class MetadataError(PilotdynError):
    """A field of the import metadata (TOML) is missing, unknown or of the wrong type."""


class MeasuredDataError(PilotdynError):
    """A measured file (CSV, or an Xsens export on the time base) is unusable."""


# ------------------------------------------------------------------------ metadata

def _axes(value):
    """``seat.axes``: the world axis of each of the seat accelerometer's x, y, z columns."""
    ok = (isinstance(value, list) and len(value) == 3
          and all(isinstance(v, str) and re.fullmatch(r"[+-]?[xyz]", v) for v in value))
    if not ok or len({v[-1] for v in value}) != 3:
        raise Mismatch
    return value


_INTERVAL = vector(2)


def _static(value):
    """``alignment.static``: "auto", "none" or an interval [t0, t1] (s) with t1 > t0."""
    if value in ("auto", "none"):
        return value
    if not isinstance(value, list) or len(value) != 2:
        raise Mismatch
    lo, hi = _INTERVAL(value)
    if hi <= lo:
        raise Mismatch("an interval [t0, t1] with t1 > t0")
    return [lo, hi]


_FIELDS = {
    "": {"name": Field(STRING), "description": Field(STRING, ""),
         "sample_rate": Field(NUMBER, positive=True, unit="Hz"),
         "max_gap": Field(NUMBER, 0.05, positive=True, unit="s"),
         "gravity": Field(NUMBER, STANDARD_GRAVITY, minimum=0.0, unit="m/s^2")},
    "frame": {"global": Field(one_of(*GLOBAL_FRAMES, ignore_case=True)),
              "heading_deg": Field(literal_or(NUMBER, "estimate", unit="deg"), "estimate")},
    "sensors": {},
    "sensors.*": {"file": Field(STRING, required=True), "segment": Field(one_of(*SEGMENTS), required=True),
                  "offset": Field(vector(3), required=True), "rotation_deg": Field(vector(3), [0.0, 0.0, 0.0]),
                  "time_offset": Field(NUMBER, 0.0), "update_rate_hz": Field(NUMBER, positive=True, unit="Hz"),
                  "gyro_unit": Field(one_of("rad/s", "deg/s"))},
    "seat": {"file": Field(STRING, required=True), "time_offset": Field(NUMBER, 0.0),
             "axes": Field(Kind('3 distinct signed world axes such as ["x", "y", "z"] or ["-y", "x", "z"]', _axes),
                           ["x", "y", "z"]),
             "remove_gravity": Field(BOOLEAN, False)},
    "collective": {"file": Field(STRING, required=True), "time_offset": Field(NUMBER, 0.0),
                   "sign": Field(one_of(1.0, -1.0, of=NUMBER), 1.0),
                   "zero": Field(literal_or(NUMBER, "static", "auto", unit="rad"), "auto")},
    "alignment": {"static": Field(Kind('"auto", "none" or an interval [t0, t1] in s', _static), "auto"),
                  "mounting": Field(one_of("static", "kinematic", "metadata"), "static"),
                  "clock_offset": Field(literal_or(NUMBER, "estimate", "none", unit="s"), "none"),
                  "gyro_bias": Field(one_of("static", "none"), "static"),
                  "min_duration": Field(NUMBER, 0.5, positive=True, unit="s"),
                  "gyro_threshold": Field(NUMBER, 0.05, positive=True, unit="rad/s"),
                  "acc_threshold": Field(NUMBER, 0.2, positive=True, unit="m/s^2")},
    "positions": {"highpass_hz": Field(NUMBER, 0.2, positive=True, unit="Hz")},
}
_TABLES = {"": ("subject", "arm", "cockpit", "frame", "sensors", "seat", "collective", "alignment", "positions",
                "sensor_model"),
           "sensors": IMUS}


@dataclass(frozen=True)
class _Metadata:
    path: Path
    doc: dict
    name: str
    description: str
    sample_rate: float | None
    max_gap: float
    gravity: float
    frame: dict
    sensors: dict
    seat: dict
    collective: dict
    alignment: dict
    highpass_hz: float
    sensor_model: dict | None = None


def _resolve(meta_path: Path, name: str) -> Path:
    p = Path(name)
    return p if p.is_absolute() else meta_path.parent / p


def _read_metadata(path: Path) -> _Metadata:
    """The metadata TOML checked against its schema (``docs/import.md``), files resolved."""
    source = f"metadata '{path}'"
    doc = read_toml(path, source, MetadataError)

    def read(table: str, fields: str | None = None) -> dict:
        return read_table(doc, table, _FIELDS[fields or table], MetadataError, source=source,
                          tables=_TABLES.get(table, ()))

    top, frame = read(""), read("frame")
    if not isinstance(doc.get("sensors"), dict):
        raise MetadataError(f"{source}: table [sensors.upper_arm] and [sensors.forearm] are missing.")
    read("sensors")
    sensors = {}
    for name in IMUS:
        if name not in doc["sensors"]:
            raise MetadataError(f"{source}: table [sensors.{name}] is missing.")
        sensors[name] = read(f"sensors.{name}", "sensors.*")
    seat, coll, align, pos = read("seat"), read("collective"), read("alignment"), read("positions")
    for table in (*sensors.values(), seat, coll):
        table["path"] = _resolve(path, table["file"])
    return _Metadata(path=path, doc=doc, name=path.stem if top["name"] is None else top["name"],
                     description=top["description"], sample_rate=top["sample_rate"], max_gap=top["max_gap"],
                     gravity=top["gravity"], frame=frame, sensors=sensors, seat=seat, collective=coll,
                     alignment=align, highpass_hz=pos["highpass_hz"], sensor_model=_sensor_model(doc, source))


def _sensor_model(doc: dict, source: str) -> dict | None:
    """``[sensor_model]``: the rig's declared sensor specs (``simulation.sensor_errors.Imperfections``
    fields), for the chain bootstrap of ``pilotdyn identify`` (estimation/bootstrap.py); None if absent."""
    if "sensor_model" not in doc:
        return None
    from ..errors import ConfigurationError
    from ..simulation.sensor_errors import REALISTIC, imperfections_from_mapping

    if not isinstance(doc["sensor_model"], dict):
        raise MetadataError(f"{source}: field sensor_model must be a table.")
    try:
        imperfections_from_mapping(doc["sensor_model"], REALISTIC, f"{source}: sensor_model")
    except ConfigurationError as exc:
        raise MetadataError(str(exc)) from None
    return dict(doc["sensor_model"])


# ------------------------------------------------------------------------ CSV

def _split(line: str, sep):
    return line.split() if sep is None else [f.strip() for f in line.split(sep)]


def read_cockpit_csv(path, columns) -> tuple[np.ndarray, dict, np.ndarray]:
    """Read a cockpit acquisition CSV (layout: ``docs/import.md``).

    Parameters
    ----------
    path : str or os.PathLike
    columns : dict of str to str
        ``{column name: quantity}`` to read, quantity ``'acceleration'`` or ``'angle'``;
        the ``time`` column is always read.

    Returns
    -------
    time : ndarray of shape (n,)
        s, as in the file (not shifted).
    values : dict of str to ndarray of shape (n,)
        SI units (m/s^2, rad); empty or ``NaN`` fields are NaN.
    lines : ndarray of shape (n,), int
        1-based line number of each row.

    Raises
    ------
    MeasuredDataError
        One sentence naming the file and the line or column: unreadable or empty file,
        missing column, missing or unknown unit, a line with fewer or more fields than the
        header (truncated line, column missing), text in a number, a missing time.
    """
    path = Path(path)
    where = f"CSV file '{path}'"
    text = read_text(path, where, MeasuredDataError, encoding="utf-8-sig")
    header_no, names, rows, row_no = _csv_rows(text, where)
    parsed = {}
    for j, raw in enumerate(names):
        m = _COLUMN.match(raw)
        parsed[(m.group("name") if m else raw.strip()).strip()] = (j, m.group("unit").strip() if m else None)
    values = {}
    for name, quantity in {"time": "time", **columns}.items():
        j, scale = _csv_column(parsed, name, quantity, header_no, where)
        values[name] = _csv_numbers(rows, row_no, j, name, where) * scale
    time = values.pop("time")
    bad = ~np.isfinite(time)
    if bad.any():
        raise MeasuredDataError(f"{where} line {row_no[int(np.argmax(bad))]}: the time is missing.")
    return time, values, np.asarray(row_no)


def _csv_rows(text: str, where: str):
    """The header's line number and column names, the data rows (lists of fields) and their
    line numbers; comments (``#``) and blank lines skipped, the separator (tab, ``;``,
    ``,``, else blanks) found on the header, one trailing empty field dropped."""
    header_no, names, sep, rows, row_no = None, None, None, [], []
    for no, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if header_no is None:
            header_no = no
            sep = next((c for c in ("\t", ";", ",") if c in line), None)
            names = _split(s, sep)
            if len(names) > 1 and names[-1] == "":
                names.pop()
            continue
        fields = _split(s, sep)
        if sep is not None and len(fields) == len(names) + 1 and fields[-1] == "":
            fields.pop()
        if len(fields) != len(names):
            rel = "fewer" if len(fields) < len(names) else "more"
            raise MeasuredDataError(f"{where} line {no} has {len(fields)} fields, {rel} than the "
                                    f"{len(names)} column names on line {header_no}.")
        rows.append(fields)
        row_no.append(no)
    if header_no is None:
        raise MeasuredDataError(f"{where} is empty: line 1 should hold the column names.")
    if not rows:
        raise MeasuredDataError(f"{where} has no data rows after its column names on line {header_no}.")
    return header_no, names, rows, row_no


def _csv_column(parsed: dict, name: str, quantity: str, header_no: int, where: str) -> tuple[int, float]:
    """The index of column ``name`` and the factor of its unit to SI (``parsed``: name ->
    (index, unit or None)); an absent column, unit or a unit not of ``quantity`` is an error."""
    if name not in parsed:
        raise MeasuredDataError(f"{where} has no column {name!r} in its column names "
                                f"(line {header_no}).")
    j, unit = parsed[name]
    if unit is None:
        example = {"time": "s", "acceleration": "m/s^2", "angle": "rad"}[quantity]
        raise MeasuredDataError(f"{where} line {header_no}: column {name} has no unit; "
                                f"write it as '{name} [{example}]'.")
    scale = _UNITS[quantity].get(unit)
    if scale is None:
        raise MeasuredDataError(f"{where} line {header_no}: column {name} has unit {unit!r}, "
                                f"expected one of {', '.join(_UNITS[quantity])}.")
    return j, scale


def _csv_numbers(rows: list, row_no: list, j: int, name: str, where: str) -> np.ndarray:
    """Field ``j`` of every row as a number (empty or ``NaN``: NaN); text is an error naming
    the line and the column."""
    col = np.empty(len(rows))
    for i, r in enumerate(rows):
        f = r[j]
        if f == "" or f.lower() == "nan":
            col[i] = np.nan
            continue
        try:
            if "_" in f:
                raise ValueError
            col[i] = float(f)
        except ValueError:
            raise MeasuredDataError(f"{where} line {row_no[i]}, column {name}: {f!r} is not a "
                                    f"number.") from None
    return col


# ------------------------------------------------------------------------ devices and gaps

@dataclass
class _Device:
    """One stream on the reference clock: times, values (n, k), the file's line numbers."""

    label: str
    path: Path
    time: np.ndarray
    values: np.ndarray
    lines: np.ndarray
    quaternion: np.ndarray | None = None
    gaps: list = field(default_factory=list)


def _xsens_data_lines(path: Path, n: int) -> np.ndarray:
    """1-based line numbers of the data rows, with read_xsens's rules."""
    lines = path.read_bytes().decode("utf-8-sig", errors="replace").split("\n")
    out, seen_names = [], False
    for no, line in enumerate(lines, start=1):
        s = line.rstrip("\r")
        if s.lstrip().startswith("//") or s.strip(" \r") == "":
            continue
        if not seen_names:
            seen_names = True
            continue
        out.append(no)
    out = np.asarray(out[:n], dtype=int)
    return out if out.size == n else np.arange(1, n + 1)


def _check_gaps(dev: _Device, max_gap: float) -> tuple[np.ndarray, list]:
    """Drop invalid rows; return the kept mask and the short gaps [(t0, t1)].

    Raises MeasuredDataError on a non-increasing time or a gap longer than ``max_gap``.
    """
    t = dev.time
    dt_all = np.diff(t)
    if np.any(dt_all <= 0):
        i = int(np.argmax(dt_all <= 0)) + 1
        raise MeasuredDataError(f"{dev.label} '{dev.path}' line {dev.lines[i]}: time is not strictly "
                                f"increasing ({t[i - 1]:.6g} s then {t[i]:.6g} s).")
    ok = np.all(np.isfinite(dev.values), axis=1)
    if dev.quaternion is not None:
        ok &= np.all(np.isfinite(dev.quaternion), axis=1)
    if ok.sum() < 2:
        raise MeasuredDataError(f"{dev.label} '{dev.path}' has fewer than 2 complete rows.")
    nominal = float(np.median(dt_all))
    idx = np.flatnonzero(ok)
    tv = t[idx]
    steps = np.diff(tv)
    gaps = []
    for k in np.flatnonzero(steps > GAP_FACTOR * nominal):
        missing = steps[k] - nominal
        line = dev.lines[idx[k + 1]]  # the first kept row after the gap
        if missing > max_gap:
            raise MeasuredDataError(
                f"{dev.label} '{dev.path}' line {line}: {missing:.3g} s of data are missing before this "
                f"line ({tv[k]:.6g} to {tv[k + 1]:.6g} s), more than max_gap = {max_gap:g} s.")
        gaps.append((float(tv[k]), float(tv[k + 1])))
    return ok, gaps, nominal


def _lowpass_for(values: np.ndarray, rate: float, target: float) -> np.ndarray:
    """Zero-phase anti-alias low-pass (Butterworth 4, 0.4 target rate) when rate > 1.1 target."""
    if rate <= 1.1 * target or values.shape[0] < 30:
        return values
    b, a = butter(4, 0.4 * target / (0.5 * rate))
    return filtfilt(b, a, values, axis=0)


def _resample(dev: _Device, ok: np.ndarray, nominal: float, grid: np.ndarray, target_rate: float):
    t = dev.time[ok]
    vals = dev.values[ok]
    vals = _lowpass_for(vals, 1.0 / nominal, target_rate)
    out = np.column_stack([np.interp(grid, t, vals[:, k]) for k in range(vals.shape[1])])
    quat = None
    if dev.quaternion is not None:
        qv = dev.quaternion[ok]
        rots = Rotation.from_quat(qv[:, [1, 2, 3, 0]])
        quat = Slerp(t, rots)(np.clip(grid, t[0], t[-1])).as_quat()[:, [3, 0, 1, 2]]
    return out, quat


# ------------------------------------------------------------------------ frames

def _rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def global_to_world(global_frame: str, heading_deg: float) -> np.ndarray:
    """Rotation ``R_WG`` (3, 3) from an Xsens global frame to pilotdyn's world.

    Parameters
    ----------
    global_frame : {'ENU', 'NWU', 'NED'}
        Xsens global frame G (file header ``// Coordinate system:``).
    heading_deg : float
        deg, compass heading of the cockpit's forward axis (world X): 0 when it points
        north, 90 when it points east (clockwise seen from above).

    Returns
    -------
    ndarray of shape (3, 3)
        ``x_W = R_WG x_G``; ``R_WG = Rz(heading) C_NG`` with ``C_NG`` the permutation from G
        to north-west-up (``GLOBAL_FRAMES``).
    """
    return _rz(math.radians(heading_deg)) @ GLOBAL_FRAMES[global_frame.upper()]


# ------------------------------------------------------------------------ positions

def integrate_position(acceleration: np.ndarray, sample_rate: float, highpass_hz: float) -> np.ndarray:
    """Displacement (n, 3) from acceleration (n, 3) by drift-free double integration.

    Mean removed, trapezoidal integration to velocity, linear trend removed, zero-phase
    (forward-backward) second-order Butterworth high-pass at ``highpass_hz``, trapezoidal
    integration to displacement, linear trend removed, the same high-pass again. (Removing
    the trend first keeps the unknown initial velocity from exciting the filter's start-up
    transient; the forward-backward passes start from Gustafsson's initial conditions, which
    make the edge transients as small as a linear filter can.)

    Parameters
    ----------
    acceleration : ndarray of shape (n, 3)
        m/s^2, uniformly sampled, in fixed axes (world axes in the importer); each column
        is integrated on its own.
    sample_rate : float
        Hz, of ``acceleration``.
    highpass_hz : float
        Hz, cut-off of the high-pass; must be between 0 and the Nyquist frequency
        ``sample_rate / 2``.

    Returns
    -------
    ndarray of shape (n, 3)
        m, displacement in the same axes, with its mean, linear trend and content below
        about ``highpass_hz`` removed.

    Raises
    ------
    MeasuredDataError
        If ``highpass_hz`` is not below the Nyquist frequency.
    """
    acc = np.asarray(acceleration, dtype=float)
    dt = 1.0 / sample_rate
    wn = highpass_hz / (0.5 * sample_rate)
    if not 0.0 < wn < 1.0:
        raise MeasuredDataError(f"positions.highpass_hz = {highpass_hz:g} Hz must be below the "
                                f"Nyquist frequency {0.5 * sample_rate:g} Hz.")
    b, a = butter(2, wn, btype="highpass")
    vel = cumulative_trapezoid(acc - acc.mean(axis=0), dx=dt, axis=0, initial=0.0)
    vel = filtfilt(b, a, detrend(vel, axis=0), axis=0, method="gust")
    pos = cumulative_trapezoid(vel, dx=dt, axis=0, initial=0.0)
    return filtfilt(b, a, detrend(pos, axis=0), axis=0, method="gust")


# ------------------------------------------------------------------------ report

@dataclass
class ImportReport:
    """What the import did and estimated.

    Attributes
    ----------
    metadata : str
        Path of the metadata file.
    sample_rate : float
        Hz, of the common time base.
    n_samples : int
    start_time : float
        s, reference-clock time of the first common sample (``time[0] == 0`` in the file).
    devices : dict
        Per file: nominal rate (Hz), time offset (s), span (s), interpolated gaps.
    interpolated : ndarray of shape (n,), bool
        Common samples that fall inside a bridged gap of some device.
    global_frame : str
    heading_deg : float
        deg, used in ``R_WG``; ``heading_estimated`` says whether it was fitted.
    heading_estimated : bool
    static_interval : (float, float) or None
        s on the common time base.
    clock : dict
        Clock offset added to the Xsens times: ``applied`` (s), ``method`` (``none``,
        ``given``, ``kinematic``), with an estimate its ``estimate``, ``stderr`` (s) and the
        fit's relative ``residual``.
    gyro_bias : dict
        Per sensor, the gyroscope bias removed (rad/s, sensor axes; the mean at rest).
    gyro_bias_stderr : dict
        Per sensor, its standard error as the bias over the excitation (rad/s per axis: the
        spread at rest over sqrt(n) and ``gyro_bias_drift_sd`` in quadrature).
    gyro_bias_drift_sd : float
        rad/s, how far the declared bias instability moves the bias from its mean at rest to
        its mean over the rest of the record (one SD).
    gyro_noise : dict
        Per sensor, the gyroscope's standard deviation at rest (rad/s per axis).
    collective_noise : float or None
        rad, the collective angle's standard deviation at rest.
    alignment : dict
        Per sensor: ``rotation_deg`` used, ``metadata_rotation_deg``, ``change_deg`` (angle
        between the two), ``uncertainty_deg``, ``tilt_disagreement_deg`` (gravity from the
        accelerometer against the orientation), ``statistical_deg``, ``method``; a kinematic
        mounting also ``covariance_deg2`` ((3, 3) deg^2, the rotation error in sensor axes,
        ``M_est = M_true exp([delta]x)``; ``uncertainty_deg`` is the square root of its
        largest eigenvalue), ``covariance_scale`` (the jackknife's variance ratio to
        Gauss-Newton) and ``uncertainty_clock_deg``.
    notes : list of str
    """

    metadata: str
    sample_rate: float = 0.0
    n_samples: int = 0
    start_time: float = 0.0
    devices: dict = field(default_factory=dict)
    interpolated: np.ndarray | None = None
    clock: dict = field(default_factory=dict)
    gyro_bias: dict = field(default_factory=dict)
    gyro_bias_stderr: dict = field(default_factory=dict)
    gyro_bias_drift_sd: float = 0.0
    gyro_noise: dict = field(default_factory=dict)
    collective_noise: float | None = None
    global_frame: str = ""
    heading_deg: float = 0.0
    heading_estimated: bool = False
    static_interval: tuple | None = None
    alignment: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-ready summary (the interpolated mask as a count and the sample indices)."""
        mask = self.interpolated if self.interpolated is not None else np.zeros(0, bool)
        return {"metadata": self.metadata, "sample_rate": self.sample_rate,
                "n_samples": self.n_samples, "start_time": self.start_time,
                "devices": self.devices, "n_interpolated": int(mask.sum()),
                "interpolated_samples": np.flatnonzero(mask).tolist(),
                "global_frame": self.global_frame, "heading_deg": self.heading_deg,
                "heading_estimated": self.heading_estimated,
                "static_interval": list(self.static_interval) if self.static_interval else None,
                "alignment": self.alignment, "clock": self.clock, "gyro_bias": self.gyro_bias,
                "gyro_bias_stderr": self.gyro_bias_stderr, "gyro_bias_drift_sd": self.gyro_bias_drift_sd,
                "gyro_noise": self.gyro_noise,
                "collective_noise": self.collective_noise,
                "notes": list(self.notes)}


# ------------------------------------------------------------------------ scenario text

def _toml_tables(prefix: str, node: dict) -> list[str]:
    """``[prefix]`` with the scalar keys, then the sub-tables recursively (a segment's
    ``inertia`` given as a table stays inline)."""
    return toml_tables(prefix, node, inline=lambda path, key: path.startswith("subject.segments") and key == "inertia")


def _scenario_text(meta: _Metadata, duration: float, rate: float, mounts, report: ImportReport) -> str:
    g = meta.gravity > 0
    lines = [f"# Body model of a measured experiment, written by 'pilotdyn import' from {meta.path.name}",
             "# (read by pilotdyn.io.scenario.parse_body_model). Subject, arm and cockpit are the",
             "# metadata's; [sensors] holds the mounting used (estimated from the static interval",
             "# when the report says so). The top-level keys are the record's: a measured",
             "# experiment has no imposed law and no law table.",
             f"name = {toml_value(meta.name)}",
             f"description = {toml_value(meta.description or 'measured (Xsens import)')}",
             f"duration = {duration!r}",
             f"sample_rate = {rate!r}",
             f"gravity = {'true' if g else 'false'}", ""]
    for key in ("subject", "arm", "cockpit"):
        if key in meta.doc and meta.doc[key]:
            lines += _toml_tables(key, meta.doc[key])
    for m in mounts:
        lines += [f"[sensors.{m.name}]", f"segment = {toml_value(m.segment)}",
                  f"offset = {toml_value([float(x) for x in m.offset])}",
                  f"rotation_deg = {toml_value([float(x) for x in np.degrees(m.rotation)])}", ""]
    lines.append("# --- import report ---")
    lines.append(f"# sample_rate {rate:g} Hz, start at {report.start_time:.6f} s on the reference "
                 f"clock, {int(report.interpolated.sum())} interpolated samples")
    lines.append(f"# global frame {report.global_frame}, heading {report.heading_deg:.3f} deg "
                 f"({'estimated' if report.heading_estimated else 'given'})")
    for name, a in report.alignment.items():
        unc = a["uncertainty_deg"]
        lines.append(f"# {name}: rotation_deg {np.round(a['rotation_deg'], 3).tolist()} ({a['method']}), "
                     f"change {a['change_deg']:.3f} deg"
                     + (f", uncertainty {unc:.3f} deg" if unc is not None else ""))
    for note in report.notes:
        lines.append(f"# note: {note}")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------ import

def _body_model(meta: _Metadata):
    """Parse subject/arm/cockpit through the scenario schema (one source of truth)."""
    from .scenario import parse_body_model

    lines = []
    for key in ("subject", "arm", "cockpit"):
        if key in meta.doc and meta.doc[key]:
            lines += _toml_tables(key, meta.doc[key])
    try:
        return parse_body_model("\n".join(lines) + "\n", f"metadata '{meta.path}'")
    except PilotdynError as exc:
        raise MetadataError(str(exc)) from None


def _load_xsens(name: str, s: dict) -> tuple[_Device, object]:
    path = s["path"]
    kw = {k: s[k] for k in ("update_rate_hz", "gyro_unit") if s[k] is not None}
    rec = read_xsens(path, **kw)
    where = f"Xsens file '{path}'"
    if rec.time is None:
        raise XsensFormatError(
            f"{where} has no time reference (SampleTimeFine empty and no update rate in its header), "
            f"so it cannot be synchronised with the other files; give sensors.{name}.update_rate_hz.")
    needs = (("Acc_X..Z", rec.specific_force,
              "the static alignment's tilt, the positions and the specific-force channel"),
             ("Gyr_X..Z", rec.angular_velocity,
              "the static-interval detection and the angular-velocity channel"),
             ("orientation (Quat_q0..q3, Mat[i][j] or Roll/Pitch/Yaw)", rec.orientation,
              "the sensor's pose, the method's main channel"))
    lacks = [(what, why) for what, arr, why in needs if arr is None]
    if lacks:
        raise XsensFormatError(
            f"{where} (sensor {name}) has no {' and no '.join(w for w, _ in lacks)}: the method "
            f"needs {'; '.join(f'{w} for {why}' for w, why in lacks)}; export them from MT "
            f"Manager as well.")
    lines = _xsens_data_lines(path, rec.n_samples)
    dev = _Device(label="Xsens file", path=path, time=rec.time + s["time_offset"],
                  values=np.column_stack([rec.specific_force, rec.angular_velocity]),
                  lines=lines, quaternion=np.asarray(rec.orientation))
    return dev, rec


#: Largest relative difference between the spans of the two Xsens files of one record.
SPAN_TOLERANCE = 0.05


def _time_basis(rec) -> str:
    if rec.time_source == "SampleTimeFine":
        return "SampleTimeFine"
    return f"PacketCounter at the declared {rec.update_rate_hz:g} Hz"


def _check_imu_spans(devices, records, checks) -> None:
    """The two Xsens files record the same test: a declared rate that is wrong shows as spans
    that differ (a 50 Hz file declared 100 Hz lasts half as long); raise naming both."""
    a, b = IMUS
    span = {k: float(np.ptp(devices[k].time[checks[k][0]])) for k in IMUS}
    longest = max(span.values())
    if longest <= 0 or abs(span[a] - span[b]) <= SPAN_TOLERANCE * longest:
        return
    short, other = (a, b) if span[a] < span[b] else (b, a)
    rec = records[short]
    hint = ""
    if rec.time_source != "SampleTimeFine" and rec.update_rate_hz:
        hint = (f" ({rec.update_rate_hz * span[short] / span[other]:.4g} Hz would make "
                f"them equal)")
    raise MeasuredDataError(
        f"Xsens file '{devices[short].path}' spans {span[short]:.3f} s ({_time_basis(rec)}) but "
        f"Xsens file '{devices[other].path}' spans {span[other]:.3f} s "
        f"({_time_basis(records[other])}): a declared update rate is wrong{hint}; check "
        f"sensors.{short}.update_rate_hz or the export's Update Rate.")


def _find_static(sf, gyro, seat_acc, g, rate, align) -> tuple[int, int] | None:
    """First run of quiet samples at least ``min_duration`` long, as [i0, i1).

    The signals are first averaged over a centred window of 0.1 ``min_duration`` (at least
    one sample), so that white sensor noise (an MTx gyroscope reads about 0.7 deg/s RMS per
    axis at 100 Hz) does not break a run at rest with its occasional peaks.
    """
    width = max(1, int(round(0.1 * align["min_duration"] * rate)))

    def smooth(x):
        if width == 1:
            return x
        kernel = np.ones(width) / width
        return np.column_stack([np.convolve(x[:, j], kernel, mode="same") for j in range(x.shape[1])])

    quiet = np.linalg.norm(smooth(seat_acc), axis=1) < align["acc_threshold"]
    for name in IMUS:
        quiet &= np.linalg.norm(smooth(gyro[name]), axis=1) < align["gyro_threshold"]
        quiet &= np.abs(np.linalg.norm(smooth(sf[name]), axis=1) - g) < align["acc_threshold"]
    need = max(2, int(round(align["min_duration"] * rate)))
    i = 0
    n = quiet.size
    while i < n:
        if quiet[i]:
            j = i
            while j < n and quiet[j]:
                j += 1
            if j - i >= need:
                return i, j
            i = j
        else:
            i += 1
    return None


def _mean_rotation(R: np.ndarray) -> tuple[np.ndarray, float]:
    """Chordal mean of rotations (n, 3, 3) and the RMS angle (rad) of the samples about it."""
    mean = Rotation.from_matrix(R).mean().as_matrix()
    ang = Rotation.from_matrix(np.einsum("ji,njk->nik", mean, R)).magnitude()
    return mean, float(np.sqrt(np.mean(ang**2)))


def _angle(u, v) -> float:
    return float(np.arccos(np.clip(np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)), -1, 1)))


def import_with_report(metadata_path) -> tuple[Experiment, ImportReport]:
    """Import a measured experiment and say what was done (see :func:`import_experiment`).

    Parameters
    ----------
    metadata_path : str or os.PathLike
        The metadata TOML (schema: ``docs/import.md``); relative file names in it are
        relative to its folder.

    Returns
    -------
    experiment : Experiment
        As :func:`import_experiment` returns it: ``source = "xsens"``, no truth, the
        channels in SI units, world frame.
    report : ImportReport
        Devices, gaps, common time base, global frame, heading, static interval, mounting
        alignment and notes.

    Raises
    ------
    MetadataError, MeasuredDataError, XsensFormatError
        One sentence naming the file and the line or field at fault.
    """
    meta = _read_metadata(Path(metadata_path))
    clock = meta.alignment["clock_offset"]
    if clock == "estimate":
        # a first pass on the nominal offsets measures the lag; the second uses it
        _, first = _import_pass(meta, 0.0, estimate_clock=True)
        lag = first.clock["estimate"]
        exp, report = _import_pass(meta, lag, estimate_clock=False)
        report.clock = dict(first.clock, applied=lag)
        _with_clock_in_mounting(meta, lag, first.clock["stderr"], report)
        report.notes.append(f"clock offset estimated from the kinematic consistency of the "
                            f"collective and the gyroscopes: {1e3 * lag:+.2f} ms "
                            f"(standard error {1e3 * first.clock['stderr']:.2f} ms) added to the "
                            f"Xsens time offsets")
        exp = _with_scenario_text(exp, meta, report)
        return replace(exp, alignment=_declared(_alignment_sigmas(report), meta)), report
    shift = 0.0 if clock == "none" else float(clock)
    exp, report = _import_pass(meta, shift, estimate_clock=False)
    report.clock = {"method": "none" if clock == "none" else "given", "applied": shift}
    return replace(exp, alignment=_declared(exp.alignment, meta)), report


def _with_clock_in_mounting(meta, lag: float, stderr: float, report) -> None:
    """The clock offset's uncertainty in each kinematic mounting's: the mounting estimated again
    with the lag at ``+-stderr`` (two more passes), half the rotation between the two added in
    quadrature to ``uncertainty_deg`` (its part ``uncertainty_clock_deg``). Measured on the
    realistic MTx record: the mounting moved with the lag by more than its Gauss-Newton
    standard error said (docs/measured.md)."""
    kinematic = [n for n, a in report.alignment.items() if a.get("method") == "kinematic" and a.get("uncertainty_deg")]
    if not kinematic or not stderr:
        return
    ends = [_import_pass(meta, lag + d, estimate_clock=False)[1].alignment for d in (stderr, -stderr)]
    for name in kinematic:
        a = report.alignment[name]
        plus, minus = (Rotation.from_rotvec(np.radians(e[name]["rotation_deg"])) for e in ends)
        # half the rotation between the two, sensor axes: the first-order response to 1 sigma
        half = 0.5 * np.degrees((plus.inv() * minus).as_rotvec())
        a["uncertainty_clock_deg"] = float(np.linalg.norm(half))
        if "covariance_deg2" in a:
            cov = np.asarray(a["covariance_deg2"]) + np.outer(half, half)
            a["covariance_deg2"] = cov.tolist()
            a["uncertainty_deg"] = float(np.sqrt(np.linalg.eigvalsh(cov)[-1]))
        else:
            a["uncertainty_deg"] = math.hypot(a["uncertainty_deg"], a["uncertainty_clock_deg"])


def _declared(alignment: dict | None, meta: _Metadata) -> dict | None:
    """The alignment record with the metadata's declared sensor model, if any."""
    if not meta.sensor_model:
        return alignment
    return dict(alignment or {}, sensor_model=dict(meta.sensor_model))


def _with_scenario_text(exp: Experiment, meta, report) -> Experiment:
    text = _scenario_text(meta, float(exp.time[-1]), float(report.sample_rate), exp.mounts, report)
    return replace(exp, scenario=text)


def _import_pass(meta, clock_shift: float, estimate_clock: bool):
    """One import with ``clock_shift`` (s) added to the Xsens time offsets.

    The steps of the module docstring, each a function: read the devices
    (:func:`_read_devices`), check their gaps and build the common time base
    (:func:`_check_devices`, :func:`_common_time_base`), resample (:func:`_resample`), map
    the frames (:func:`_global_frame`, :func:`_channels`), find the static interval and the
    heading (:func:`_static_interval`, :func:`_heading`), remove the gyroscope bias
    (:func:`_remove_gyro_bias`), align the mountings (:func:`_static_mounting`,
    :func:`_kinematic_refinement`), zero the collective (:func:`_zero_collective`) and
    integrate the positions (:func:`_positions`). With ``estimate_clock`` the pass stops after
    the bias and returns ``(None, report)`` with ``report.clock`` the measured lag.
    """
    report = ImportReport(metadata=str(meta.path))
    body = _body_model(meta)
    devices, records = _read_devices(meta, clock_shift)
    checks = _check_devices(meta, devices, records, report)
    base = _common_time_base(meta, devices, checks, report)
    resampled = {key: _resample(dev, *checks[key], base.grid, base.rate) for key, dev in devices.items()}
    gframe = _global_frame(meta, records)
    report.global_frame = gframe
    ch = _channels(meta, resampled)

    mech = body.build_mechanism()
    meta_mounts = [ImuMount(name, meta.sensors[name]["segment"], meta.sensors[name]["offset"],
                            np.radians(meta.sensors[name]["rotation_deg"])) for name in IMUS]
    data = mech.model.createData()
    pin.forwardKinematics(mech.model, data, mech.q0())
    W_R_seg = {m.name: data.oMi[mech.body_joints[m.segment]].rotation.copy() for m in meta_mounts}
    static = _static_interval(meta, base, ch, report)
    heading = _heading(meta, gframe, static, ch, meta_mounts, W_R_seg, report)
    R_WS = _world_orientations(gframe, heading, ch.R_GS)
    _remove_gyro_bias(meta, static, ch, report, base.rate)
    if estimate_clock:
        report.clock = _estimate_clock(ch.gyro, ch.collective_raw, base.time, base.rate, static, meta)
        return None, report

    mounts = _static_mounting(meta, static, ch, R_WS, meta_mounts, W_R_seg, report)
    if meta.alignment["mounting"] == "kinematic" and static is not None:
        mounts, R_WS = _kinematic_refinement(meta, mech, mounts, meta_mounts, gframe, static, ch, base,
                                             W_R_seg, R_WS, report)
    if meta.alignment["mounting"] != "metadata" and static is None:
        report.notes.append("no static interval: the metadata mountings are used as they are")
    report.notes.append("sensor offsets are taken from the metadata: a static interval does not "
                        "observe them")
    collective = _zero_collective(meta, static, ch, report)
    seat_pos, imus = _positions(meta, mech, mounts, ch, R_WS, base.rate)
    time = base.time
    text = _scenario_text(meta, float(time[-1]), float(base.rate), mounts, report)
    exp = Experiment(time=time, seat_position=seat_pos, seat_acceleration=ch.seat_acc,
                     collective_angle=collective, imus=imus, mounts=tuple(mounts), source="xsens",
                     scenario=text, truth=None, noise={}, alignment=_alignment_sigmas(report))
    return exp, report


@dataclass(frozen=True)
class _TimeBase:
    """The common uniform time base: ``grid`` (n,) s on the reference clock, ``rate`` Hz,
    ``start`` s (``grid[0]``); ``time`` is ``grid - start`` (from 0, as in the file)."""

    grid: np.ndarray
    rate: float
    start: float

    @property
    def time(self) -> np.ndarray:
        return self.grid - self.start


@dataclass
class _Channels:
    """The channels on the common time base, before the frames are mapped to the world.

    ``sf``, ``gyro`` (n, 3) per sensor (m/s^2, rad/s, sensor axes; the bias is removed from
    ``gyro`` in place), ``R_GS`` (n, 3, 3) per sensor (sensor to Xsens global),
    ``seat_acc`` (n, 3) m/s^2 world axes, ``collective_raw`` (n,) rad before its zero.
    """

    sf: dict
    gyro: dict
    R_GS: dict
    seat_acc: np.ndarray
    collective_raw: np.ndarray


def _read_devices(meta: _Metadata, clock_shift: float) -> tuple[dict, dict]:
    """Step 1: every device on the reference clock (its ``time_offset`` added; the Xsens files
    also ``clock_shift``), and the two Xsens records."""
    devices, records = {}, {}
    for name in IMUS:
        devices[name], records[name] = _load_xsens(name, meta.sensors[name])
        devices[name].time = devices[name].time + clock_shift
    # seat: x, y, z columns, each optional but at least one
    seat_path = meta.seat["path"]
    header_cols = _csv_columns(seat_path)
    present = [c for c in SEAT_COLUMNS if c in header_cols]
    if not present:
        raise MeasuredDataError(f"CSV file '{seat_path}' has none of the columns "
                                f"{', '.join(SEAT_COLUMNS)}.")
    t, vals, lines = read_cockpit_csv(seat_path, {c: "acceleration" for c in present})
    seat_local = np.column_stack([vals[c] if c in vals else np.zeros_like(t) for c in SEAT_COLUMNS])
    devices["seat"] = _Device("CSV file", seat_path, t + meta.seat["time_offset"], seat_local, lines)
    coll_path = meta.collective["path"]
    t, vals, lines = read_cockpit_csv(coll_path, {COLLECTIVE_COLUMN: "angle"})
    devices["collective"] = _Device("CSV file", coll_path, t + meta.collective["time_offset"],
                                    vals[COLLECTIVE_COLUMN][:, None], lines)
    return devices, records


def _check_devices(meta: _Metadata, devices: dict, records: dict, report: ImportReport) -> dict:
    """Step 2a: each device's valid rows and nominal step, ``{key: (ok, nominal)}``.

    Its gaps go to ``dev.gaps`` and, with its rate, offset and span, to ``report.devices``;
    raises on a gap longer than ``max_gap`` or Xsens spans that disagree.
    """
    checks = {}
    for key, dev in devices.items():
        ok, gaps, nominal = _check_gaps(dev, meta.max_gap)
        checks[key] = (ok, nominal)
        dev.gaps = gaps
        report.devices[key] = {"file": str(dev.path), "rate_hz": 1.0 / nominal,
                               "time_offset": _offset(meta, key),
                               "span": [float(dev.time[ok][0]), float(dev.time[ok][-1])],
                               "gaps": gaps}
    _check_imu_spans(devices, records, checks)
    return checks


def _common_time_base(meta: _Metadata, devices: dict, checks: dict, report: ImportReport) -> _TimeBase:
    """Step 2b: the uniform time base over the span every device covers, at the metadata's
    ``sample_rate`` (default: the upper-arm sensor's); the samples inside a bridged gap are
    flagged in ``report.interpolated``. Raises when the files overlap on fewer than 10 samples."""
    # default rate: the upper-arm sensor's, rounded (a median of float steps is not exact)
    rate = meta.sample_rate or float(f"{report.devices['upper_arm']['rate_hz']:.6g}")
    start = max(float(dev.time[checks[k][0]][0]) for k, dev in devices.items())
    end = min(float(dev.time[checks[k][0]][-1]) for k, dev in devices.items())
    if end <= start:
        spans = ", ".join(f"{d.path.name} {report.devices[k]['span'][0]:.3f}..{report.devices[k]['span'][1]:.3f} s"
                          for k, d in devices.items())
        raise MeasuredDataError(f"metadata '{meta.path}': the files do not overlap in time ({spans}); "
                                f"check the time_offset fields.")
    n = int(math.floor((end - start) * rate * (1 + 1e-12))) + 1
    if n < 10:
        raise MeasuredDataError(f"metadata '{meta.path}': the files overlap on {end - start:.3g} s only, "
                                f"fewer than 10 samples at {rate:g} Hz.")
    grid = start + np.arange(n) / rate
    report.sample_rate, report.n_samples, report.start_time = float(rate), n, start
    interpolated = np.zeros(n, dtype=bool)
    for dev in devices.values():
        for a, b in dev.gaps:
            tol = 1e-6 / rate
            interpolated |= (grid > a + tol) & (grid < b - tol)
    report.interpolated = interpolated
    if interpolated.any():
        report.notes.append(f"{int(interpolated.sum())} samples interpolated across short gaps")
    return _TimeBase(grid=grid, rate=rate, start=start)


def _global_frame(meta: _Metadata, records: dict) -> str:
    """Step 4a: the Xsens global frame (ENU, NWU or NED) of the headers and ``frame.global``;
    raises when they contradict each other or neither names it."""
    header_frames = {name: records[name].coordinate_system for name in IMUS}
    given = meta.frame.get("global")
    frames = set()
    for name in IMUS:
        hf = header_frames[name]
        if hf is not None and hf not in GLOBAL_FRAMES:
            raise MeasuredDataError(f"Xsens file '{meta.sensors[name]['path']}': coordinate system "
                                    f"{hf!r} is not one of {', '.join(GLOBAL_FRAMES)}.")
        if hf is not None and given is not None and hf != given.upper():
            raise MetadataError(f"metadata '{meta.path}': field frame.global = {given!r} contradicts the "
                                f"header of '{meta.sensors[name]['path']}' ({hf}).")
        frames.add(hf or (given.upper() if given else None))
    if None in frames:
        raise MetadataError(f"metadata '{meta.path}': field frame.global is missing and an Xsens header "
                            f"does not name its coordinate system (ENU, NWU or NED).")
    if len(frames) > 1:
        raise MeasuredDataError(f"metadata '{meta.path}': the two Xsens files use different global "
                                f"frames ({', '.join(sorted(frames))}).")
    return frames.pop()


def _channels(meta: _Metadata, resampled: dict) -> _Channels:
    """Step 4b: the resampled devices as channels: the seat's axes mapped to the world
    (``seat.axes``, gravity removed if asked), the collective signed (``collective.sign``)."""
    A = np.zeros((3, 3))
    for j, ax in enumerate(meta.seat["axes"]):
        A["xyz".index(ax[-1]), j] = -1.0 if ax.startswith("-") else 1.0
    seat_acc = resampled["seat"][0] @ A.T
    if meta.seat["remove_gravity"]:
        seat_acc[:, 2] -= meta.gravity
    return _Channels(sf={name: resampled[name][0][:, :3] for name in IMUS},
                     gyro={name: resampled[name][0][:, 3:] for name in IMUS},
                     R_GS={name: Rotation.from_quat(resampled[name][1][:, [1, 2, 3, 0]]).as_matrix()
                           for name in IMUS},
                     seat_acc=seat_acc, collective_raw=meta.collective["sign"] * resampled["collective"][0][:, 0])


def _static_interval(meta: _Metadata, base: _TimeBase, ch: _Channels, report: ImportReport):
    """Step 5a: the static interval ``(i0, i1)`` of the common samples (given as ``[t0, t1]``,
    detected with ``"auto"``) or None; raises when a given one holds fewer than 2 samples."""
    static_opt = meta.alignment["static"]
    static = None
    if isinstance(static_opt, list):
        i0 = int(np.searchsorted(base.grid - base.start, static_opt[0] - 1e-9))
        i1 = int(np.searchsorted(base.grid - base.start, static_opt[1] + 1e-9))
        if i1 - i0 < 2:
            raise MetadataError(f"metadata '{meta.path}': field alignment.static {static_opt} holds "
                                f"fewer than 2 samples of the common time base.")
        static = (i0, i1)
    elif static_opt == "auto":
        static = _find_static(ch.sf, ch.gyro, ch.seat_acc, meta.gravity, base.rate, meta.alignment)
    if static is not None:
        report.static_interval = (float(base.grid[static[0]] - base.start),
                                  float(base.grid[static[1] - 1] - base.start))
    return static


def _fit_heading(mounts, gframe: str, static, ch: _Channels, W_R_seg: dict) -> float:
    """deg, the heading that best maps the sensors' mean orientation at rest onto the
    mountings' (the yaw of ``sum (C R_GS) (R_seg R_mount)^T``)."""
    C = GLOBAL_FRAMES[gframe]
    H = np.zeros((3, 3))
    for m in mounts:
        Rbar, _ = _mean_rotation(ch.R_GS[m.name][static[0]:static[1]])
        H += (C @ Rbar) @ (W_R_seg[m.name] @ m.rotation_matrix).T
    return math.degrees(math.atan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1]))


def _heading(meta: _Metadata, gframe: str, static, ch: _Channels, meta_mounts, W_R_seg: dict,
             report: ImportReport) -> float:
    """Step 5b: deg, the heading given (``frame.heading_deg``) or fitted to the metadata
    mountings at the static interval; raises when it is to be estimated without one."""
    heading = meta.frame.get("heading_deg", "estimate")
    if heading == "estimate":
        if static is None:
            raise MetadataError(f"metadata '{meta.path}': field frame.heading_deg = 'estimate' needs a "
                                f"static interval and none was found; give the heading in degrees or "
                                f"alignment.static = [t0, t1].")
        heading = _fit_heading(meta_mounts, gframe, static, ch, W_R_seg)
        report.heading_estimated = True
        report.notes.append("heading fitted to the metadata mountings at the static interval: a yaw "
                            "error common to both approximate mountings goes into the heading")
    report.heading_deg = float(heading)
    return heading


def _world_orientations(gframe: str, heading: float, R_GS: dict) -> dict:
    """Each sensor's orientation (n, 3, 3) sensor to world: ``R_WS = R_WG R_GS``."""
    R_WG = global_to_world(gframe, heading)
    return {name: np.einsum("ij,njk->nik", R_WG, R_GS[name]) for name in IMUS}


def _remove_gyro_bias(meta: _Metadata, static, ch: _Channels, report: ImportReport, rate: float) -> None:
    """Step 5c: the gyroscopes' mean at rest removed (``alignment.gyro_bias = "static"``), with
    its standard error and the noise at rest in the report.

    The standard error is of the bias the record needs, the one over the excitation: the
    mean at rest's white-noise error (the spread at rest over the samples' count) and, in
    quadrature, how far the bias instability moves it from the rest to the rest of the record
    (:func:`pilotdyn.simulation.sensor_errors.bias_drift_sd` with the metadata's
    ``[sensor_model]`` ``gyro_bias_instability_dps`` and ``bias_time_constant``, or the MTx's;
    ``gyro_bias_drift_sd`` in the report). Without the drift the bias over the excitation was
    covered 48 % of the time with gyroscopes of 0.01 deg/s/sqrt(Hz) (docs/measured.md)."""
    if static is None or meta.alignment["gyro_bias"] != "static":
        return
    from ..simulation.sensor_errors import DEG, bias_drift_sd, declared_sensor_model

    model, _ = declared_sensor_model(meta.sensor_model)
    gyro = ch.gyro
    n = next(iter(gyro.values())).shape[0]
    drift = 0.0
    if static[1] < n:
        drift = bias_drift_sd(model.gyro_bias_instability_dps * DEG, model.bias_time_constant,
                              (static[0] / rate, static[1] / rate), (static[1] / rate, n / rate))
    report.gyro_bias_drift_sd = drift
    # the gyroscopes' bias is their mean at rest (what a fusion filter does when still)
    for name in IMUS:
        bias = gyro[name][static[0]:static[1]].mean(axis=0)
        report.gyro_noise[name] = gyro[name][static[0]:static[1]].std(axis=0).tolist()
        white = np.asarray(report.gyro_noise[name]) / math.sqrt(static[1] - static[0])
        report.gyro_bias_stderr[name] = np.hypot(white, drift).tolist()
        gyro[name] = gyro[name] - bias
        report.gyro_bias[name] = bias.tolist()


def _static_mounting(meta: _Metadata, static, ch: _Channels, R_WS: dict, meta_mounts, W_R_seg: dict,
                     report: ImportReport) -> list:
    """Step 5d: each sensor's mounting from its mean orientation at rest (``mounting`` static or
    kinematic, with a static interval), else the metadata's; ``report.alignment`` says which,
    the change and the uncertainty (statistical and accelerometer-tilt disagreement)."""
    g = meta.gravity
    mounts = []
    for m in meta_mounts:
        entry = {"metadata_rotation_deg": np.degrees(m.rotation).tolist()}
        use_static = meta.alignment["mounting"] in ("static", "kinematic") and static is not None
        if use_static:
            sl = slice(*static)
            Rbar, spread = _mean_rotation(R_WS[m.name][sl])
            M = W_R_seg[m.name].T @ Rbar
            rotvec = Rotation.from_matrix(M).as_rotvec()
            stat = spread / math.sqrt(static[1] - static[0])
            if g > 0:
                fbar = ch.sf[m.name][sl].mean(axis=0)
                up_pred = Rbar.T @ np.array([0.0, 0.0, 1.0])
                tilt = _angle(fbar, up_pred)
            else:
                tilt = float("nan")
            entry.update(method="static", statistical_deg=math.degrees(stat),
                         tilt_disagreement_deg=math.degrees(tilt) if g > 0 else None)
            unc = math.hypot(stat, tilt if g > 0 else 0.0)
            entry["uncertainty_deg"] = math.degrees(unc)
            mount = ImuMount(m.name, m.segment, m.offset, rotvec)
        else:
            entry.update(method="metadata", statistical_deg=None, tilt_disagreement_deg=None,
                         uncertainty_deg=None)
            mount = m
        change = Rotation.from_matrix(m.rotation_matrix.T @ mount.rotation_matrix).magnitude()
        entry["rotation_deg"] = np.degrees(mount.rotation).tolist()
        entry["change_deg"] = math.degrees(change)
        report.alignment[m.name] = entry
        mounts.append(mount)
    return mounts


def _kinematic_refinement(meta: _Metadata, mech, mounts, meta_mounts, gframe: str, static, ch: _Channels,
                          base: _TimeBase, W_R_seg: dict, R_WS: dict, report: ImportReport):
    """Step 5e (``mounting = "kinematic"``): the static mountings refined with the gyroscopes
    and the collective (:func:`_kinematic_mounting`); an estimated heading is fitted again to
    them. Returns the mountings and the sensors' world orientations."""
    mounts = _kinematic_mounting(mech, mounts, meta_mounts, ch.gyro, ch.sf, ch.collective_raw, base.time,
                                 base.rate, static, W_R_seg, report, _gravity_tilt_sd(meta))
    if report.heading_estimated:
        # the heading again, now from the refined mountings (each sensor's own yaw is known)
        heading = _fit_heading(mounts, gframe, static, ch, W_R_seg)
        report.heading_deg = float(heading)
        R_WS = _world_orientations(gframe, heading, ch.R_GS)
        report.notes.append("heading fitted again with the kinematic mountings")
    return mounts, R_WS


def _zero_collective(meta: _Metadata, static, ch: _Channels, report: ImportReport) -> np.ndarray:
    """Step 5f: rad, the collective angle less its zero (``collective.zero``: "static" = mean
    over the static interval, where q = 0 as the mounting estimate assumes; "auto" = the same
    when there is a static interval, else nothing; or a number); its noise at rest reported."""
    zero = meta.collective["zero"]
    coll_raw = ch.collective_raw
    if zero == "static" or (zero == "auto" and static is not None):
        if static is None:
            raise MetadataError(f"metadata '{meta.path}': field collective.zero = 'static' needs a "
                                f"static interval and none was found.")
        zero_value = float(coll_raw[static[0]:static[1]].mean())
        report.notes.append(f"collective zero {zero!r}: mean over the static interval, "
                            f"{zero_value:.6g} rad")
    elif zero == "auto":
        zero_value = 0.0
        report.notes.append("collective zero 'auto': no static interval, the readings are used as "
                            "they are")
    else:
        zero_value = float(zero)
    collective = coll_raw - zero_value
    if static is not None:
        report.collective_noise = float(np.std(collective[static[0]:static[1]]))
    return collective


def _positions(meta: _Metadata, mech, mounts, ch: _Channels, R_WS: dict, rate: float):
    """Step 6: seat position (n, 3) m from 0, and each sensor's channels, its position the seat's
    plus its initial place plus the double integral of its acceleration relative to the seat
    (world axes, gravity removed, drift removed by :func:`integrate_position`)."""
    gvec = np.array([0.0, 0.0, -meta.gravity])
    seat_pos = integrate_position(ch.seat_acc, rate, meta.highpass_hz)
    seat_pos -= seat_pos[0]
    frame_ids = add_imu_frames(mech, mounts)
    data = mech.model.createData()
    pin.forwardKinematics(mech.model, data, mech.q0())
    pin.updateFramePlacements(mech.model, data)
    imus = {}
    for m in mounts:
        rel0 = data.oMf[frame_ids[m.name]].translation.copy()
        acc_rel = np.einsum("nij,nj->ni", R_WS[m.name], ch.sf[m.name]) + gvec - ch.seat_acc
        rel = integrate_position(acc_rel, rate, meta.highpass_hz)
        imus[m.name] = ImuChannels(position=seat_pos + rel0 + rel,
                                   orientation=quaternion_wxyz(R_WS[m.name]),
                                   specific_force=ch.sf[m.name], angular_velocity=ch.gyro[m.name])
    return seat_pos, imus


def _alignment_sigmas(report: "ImportReport") -> dict:
    """One standard deviation of each alignment estimate, for :attr:`Experiment.alignment`:
    ``mounting_deg`` (largest principal sigma per sensor, deg), ``mounting_covariance_deg2``
    (per kinematic mounting, the (3, 3) covariance in sensor axes, deg^2), ``clock_offset_s``,
    ``gyro_bias`` (rad/s per axis) and ``noise_at_rest``."""
    out = {"mounting_deg": {n: float(a["uncertainty_deg"]) for n, a in report.alignment.items()
                            if a.get("uncertainty_deg")},
           "mounting_covariance_deg2": {n: a["covariance_deg2"] for n, a in report.alignment.items()
                                        if a.get("covariance_deg2") is not None},
           "gyro_bias": dict(report.gyro_bias_stderr),
           # not alignment: the noise at rest, for the noise draws of pilotdyn.estimation.uncertainty
           "noise_at_rest": ({"gyro": dict(report.gyro_noise), "collective": report.collective_noise}
                             if report.gyro_noise and report.collective_noise else {})}
    if report.clock and report.clock.get("stderr"):
        out["clock_offset_s"] = float(report.clock["stderr"])
    return {k: v for k, v in out.items() if v}


def _offset(meta: _Metadata, key: str) -> float:
    if key in IMUS:
        return meta.sensors[key]["time_offset"]
    return meta.seat["time_offset"] if key == "seat" else meta.collective["time_offset"]


def _csv_columns(path: Path) -> set:
    """Column names (units stripped) of a CSV file's header line; empty set if unreadable."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError):
        return set()
    for line in text.splitlines():
        s = line.strip()
        if s and not s.startswith("#"):
            sep = next((c for c in ("\t", ";", ",") if c in line), None)
            out = set()
            for raw in _split(s, sep):
                m = _COLUMN.match(raw)
                out.add((m.group("name") if m else raw).strip())
            return out
    return set()


def import_experiment(metadata_path) -> Experiment:
    """Import a measured experiment described by a metadata TOML.

    Parameters
    ----------
    metadata_path : str or os.PathLike
        The metadata file (schema: ``docs/import.md``); relative file names in it are
        relative to its folder.

    Returns
    -------
    Experiment
        ``source = "xsens"``, no truth, uniform time from 0; the channels of ``docs/experiment-file.md`` in SI units,
        world frame (X forward, Y left, Z up). Its ``scenario`` text names the subject,
        cockpit and mounting the way :func:`pilotdyn.io.scenario.parse_body_model` reads them.

    Raises
    ------
    MetadataError, MeasuredDataError, XsensFormatError
        One sentence naming the file and the line or field at fault.
    """
    return import_with_report(metadata_path)[0]


# ------------------------------------------------------------------------ command line

def metadata_inputs(metadata_path) -> tuple[Path, ...]:
    """The files an import reads: the metadata itself and the exports and CSV files it names.

    Parameters
    ----------
    metadata_path : str or os.PathLike
        The metadata TOML (docs/import.md).

    Returns
    -------
    tuple of pathlib.Path
        The metadata file, the two sensors' exports, the seat and collective files.

    Raises
    ------
    MetadataError
        If the metadata cannot be read or a field is at fault.
    """
    meta = _read_metadata(Path(metadata_path))
    return (meta.path, *(s["path"] for s in meta.sensors.values()), meta.seat["path"],
            meta.collective["path"])


#: s, the clock-offset search range.
MAX_CLOCK_OFFSET = 0.1


def _estimate_clock(gyro, collective, time, rate, static, meta) -> dict:
    """Lag of the cockpit clock against the Xsens one (``estimation.calibration``)."""
    from ..estimation.calibration import estimate_clock_offset

    mask = np.ones(time.size, dtype=bool)
    rest = None
    if static is not None:
        mask &= time > time[static[1] - 1] + 1.5  # past the excitation's ramp (non-stationary)
        # the gyroscopes' noise at rest, away from the band-pass's start and the excitation's ramp
        rest = (time > time[0] + 0.5) & (time > time[static[0]]) & (time < time[static[1] - 1] - 0.2)
    lag, stderr, rel = estimate_clock_offset(time, np.hstack([gyro[n] for n in IMUS]), collective,
                                             rate, MAX_CLOCK_OFFSET, mask, noise_mask=rest)
    if abs(lag) > 0.98 * MAX_CLOCK_OFFSET:
        raise MeasuredDataError(
            f"metadata '{meta.path}': the clock offset between the Xsens files and the cockpit CSV "
            f"is beyond the +-{1e3 * MAX_CLOCK_OFFSET:g} ms searched (best lag {1e3 * lag:+.1f} ms, "
            f"relative residual {rel:.2f}); set the sensors' time_offset closer to the truth.")
    return {"method": "kinematic", "estimate": lag, "stderr": stderr, "residual": rel}


def _gravity_tilt_sd(meta: _Metadata) -> float:
    """rad, the up direction's error per axis from the accelerometers' bias at rest: the
    metadata's ``[sensor_model]`` ``acc_bias`` and ``acc_bias_instability`` (in quadrature), or
    the MTx's (``simulation.sensor_errors.REALISTIC``) when it declares none, over ``gravity``."""
    from ..simulation.sensor_errors import declared_sensor_model

    model, _ = declared_sensor_model(meta.sensor_model)
    g = float(meta.gravity)
    return math.hypot(model.acc_bias, model.acc_bias_instability) / g if g > 0 else 0.0


def _kinematic_mounting(mech, mounts, meta_mounts, gyro, sf, collective, time, rate, static,
                        W_R_seg, report, tilt_sd: float = 0.0):
    """Refine the static mounting with the gyroscopes and the collective (issue 17); ``tilt_sd``
    (rad) the gravity pairs' up-direction error (:func:`_gravity_tilt_sd`)."""
    from scipy.interpolate import CubicSpline

    from ..estimation.calibration import MOUNTING_BLOCKS, band, rate_model, refine_mounting

    segs = {m.name: m.segment for m in mounts}
    model = rate_model(mech, set(segs.values()))
    c_rate = CubicSpline(time, collective)(time, 1)
    rest = slice(static[0] + int(0.5 * rate), max(static[0] + int(0.5 * rate) + 2, static[1] - int(0.5 * rate)))
    noise = {n: float(np.sqrt(np.mean(band(gyro[n], rate)[rest] ** 2))) for n in IMUS}
    noise["collective"] = max(float(np.sqrt(np.mean(band(c_rate, rate)[rest] ** 2))), 1e-9)
    moving = time > time[static[1] - 1] + 1.0
    pairs = {m.name: (sf[m.name][static[0]:static[1]].mean(axis=0),
                      W_R_seg[m.name].T @ np.array([0.0, 0.0, 1.0])) for m in mounts}
    M, stderr, info = refine_mounting(model, segs, {n: gyro[n][moving] for n in IMUS}, c_rate[moving],
                                      rate, {m.name: m.rotation_matrix for m in mounts}, pairs, noise,
                                      jackknife_blocks=MOUNTING_BLOCKS, gravity_tilt_sd=tilt_sd)
    out = []
    for m, m_meta in zip(mounts, meta_mounts):
        entry = report.alignment[m.name]
        ratio = info["residual_rms"][m.name] / max(noise[m.name], 1e-12)
        entry.update(method="kinematic", static_rotation_deg=entry["rotation_deg"],
                     uncertainty_deg=stderr[m.name], kinematic_residual=info["residual_rms"][m.name],
                     gyro_noise=noise[m.name], residual_to_noise=ratio)
        new = ImuMount(m.name, m.segment, m.offset, Rotation.from_matrix(M[m.name]).as_rotvec())
        # the covariance in sensor axes (M_est = M_true exp([delta]x)): delta = M^T theta
        Mk = M[m.name]
        entry["covariance_deg2"] = (np.degrees(1.0) ** 2 * Mk.T @ info["covariance"][m.name] @ Mk).tolist()
        entry["covariance_scale"] = info["jackknife_scale"][m.name]
        entry["covariance_gravity_deg2"] = (np.degrees(1.0) ** 2 * Mk.T @ info["covariance_gravity"][m.name]
                                            @ Mk).tolist()
        entry["rotation_deg"] = np.degrees(new.rotation).tolist()
        entry["change_deg"] = math.degrees(Rotation.from_matrix(
            m_meta.rotation_matrix.T @ new.rotation_matrix).magnitude())
        if ratio > 3.0:
            report.notes.append(
                f"sensor {m.name}: its gyroscope is inconsistent with the mechanism's motion (residual "
                f"{info['residual_rms'][m.name]:.3g} rad/s, {ratio:.1f} times its noise at rest): a wrong "
                f"segment, a sensor loose on its strap or a clock offset is the likely cause")
        out.append(new)
    return out
