"""A simulated experiment written as a rig records it (``pilotdyn export-measured``, issue 17).

:func:`export_measured` takes a simulated :class:`~pilotdyn.simulation.experiment.Experiment`
(with its truth) and writes, in one folder:

* one Xsens MT Manager 4.x text export per arm sensor (the MTx / Xbus generation's layout:
  ``PacketCounter``, empty ``SampleTimeFine`` / date / ``UTC_*`` columns, ``Acc``, ``Gyr``,
  ``Mag``, ``Mat``), at the Xsens rate, with a few lost packets;
* ``cockpit.csv``: seat accelerometer and collective sensor on the acquisition's own clock
  (1 kHz by default), offset from the Xsens clock by an unknown amount;
* ``metadata.toml`` that ``pilotdyn import`` reads: the nominal mounting, the nominal time
  offset, heading to be estimated, static interval detected, collective zero ``"auto"``;
* ``truth.json``: what the rig hid (true mounting, clock offset, heading, biases, lost
  packets). The import never reads it; it is there to score an estimate.

The imperfection models are in :mod:`pilotdyn.simulation.sensor_errors`; their figures and
sources in ``docs/measured.md``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicHermiteSpline, CubicSpline
from scipy.spatial.transform import Rotation

from ..errors import ConfigurationError, ExperimentFileError
from ..model.sensors import add_imu_frames, imu_channels
from ..simulation.sensor_errors import (
    DEG,
    CALIBRATED_MOUNTING,
    PERFECT,
    REALISTIC,
    Imperfections,
    dropped_packets,
    fusion_orientation,
    imperfections_from_mapping,
    inertial_errors,
    perturbed_mount,
    quantise,
    white_sigma,
)
from ..toml_text import toml_tables, toml_value
from .files import atomic_path, read_toml, write_json
from .importer import global_to_world
from .xsens import write_xsens

__all__ = ["ExportedSet", "export_measured", "exported_truth", "load_imperfections"]

#: Device ids written in the headers and file names (MT Manager names files ..._<id>.txt).
DEVICE_IDS = {"upper_arm": "00300A11", "forearm": "00300A12"}
#: s, cockpit-clock time at which the Xsens recording starts (nominal, as the metadata says).
DAQ_LEAD = 0.5
#: deg, the collective sensor's reading at the model's initial configuration.
COLLECTIVE_READING_AT_REST_DEG = 12.5
#: Earth field (north-west-up, a.u. normalised to 1) at 65 deg dip, plus a constant
#: disturbance from the shaker's steel; the magnetometer is written, never used.
EARTH_FIELD_NWU = np.array([math.cos(65 * DEG), 0.0, -math.sin(65 * DEG)])
STEEL_FIELD_NWU = np.array([0.15, -0.10, 0.05])


@dataclass(frozen=True)
class ExportedSet:
    """What :func:`export_measured` wrote.

    Attributes
    ----------
    folder : pathlib.Path
    metadata : pathlib.Path
        ``metadata.toml`` for ``pilotdyn import``.
    xsens : dict of str to pathlib.Path
        Per sensor, its MT Manager export.
    cockpit : pathlib.Path
        ``cockpit.csv``.
    truth : dict
        The hidden values (also in ``truth.json``).
    """

    folder: Path
    metadata: Path
    xsens: dict
    cockpit: Path
    truth: dict


#: fields of Imperfections that are this lab's facts, not the sensors' specs: not declared
HIDDEN_SPECS = ("heading_deg",)


def load_imperfections(spec: str | None) -> Imperfections:
    """``None`` or ``'realistic'`` -> :data:`REALISTIC`; ``'perfect'`` -> :data:`PERFECT`;
    ``'calibrated-mounting'`` -> :data:`CALIBRATED_MOUNTING` (realistic sensors, the mounting
    stated by a calibration to 0.1 deg and 0.25 mm); else a TOML file whose ``[imperfections]`` table (or top level) overrides
    :data:`REALISTIC` field by field.

    Parameters
    ----------
    spec : str or None

    Returns
    -------
    Imperfections

    Raises
    ------
    ConfigurationError
        Unreadable or invalid file, unknown field.
    """
    if spec is None or spec == "realistic":
        return REALISTIC
    if spec == "perfect":
        return PERFECT
    if spec == "calibrated-mounting":
        return CALIBRATED_MOUNTING
    where = f"imperfections file '{spec}'"
    doc = read_toml(spec, where, ConfigurationError)
    table = doc.get("imperfections", doc)
    if not isinstance(table, dict):
        raise ConfigurationError(f"{where}: [imperfections] must be a table")
    return imperfections_from_mapping(table, REALISTIC, where)


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), *key]))


def _tables(prefix: str, node: dict) -> list[str]:
    """``[prefix]`` and its sub-tables (a segment's ``inertia`` table stays inline)."""
    return toml_tables(prefix, node, inline=lambda path, key: key == "inertia")


def export_measured(experiment, folder, imperfections: Imperfections = REALISTIC,
                    seed: int = 0, source_name: str = "") -> ExportedSet:
    """Write a simulated experiment as a measured set (module docstring).

    Parameters
    ----------
    experiment : Experiment
        Simulated (with ``truth``); its scenario text gives subject, cockpit and nominal
        mounting. Its sample rate must be a multiple of ``imperfections.xsens_rate_hz``.
    folder : str or os.PathLike
        New or existing folder without a measured set in it (a folder that already holds a
        ``metadata.toml`` or ``truth.json`` is refused); each file is written atomically
        (``io.files.atomic_path``).
    imperfections : Imperfections
        What the rig does (``simulation.sensor_errors``).
    seed : int
        Seed of every random draw (mounting, clock offset, noise, lost packets).
    source_name : str
        Named in the metadata's description.

    Returns
    -------
    ExportedSet

    Raises
    ------
    ExperimentFileError
        The experiment has no truth (not simulated), a rate the Xsens rate does not divide,
        or ``folder`` already holds a measured set.
    """
    imp = imperfections
    folder = Path(folder)
    scenario, ratio = _checked_export(experiment, imp, folder)
    folder.mkdir(parents=True, exist_ok=True)
    g = np.asarray(experiment.truth.gravity, dtype=float)
    record = _with_rest(experiment, imp.static_duration)

    # the mounting the straps really gave
    nominal = tuple(scenario.model.mounts)
    true_mounts = tuple(perturbed_mount(m, imp.mounting_rotation_deg, imp.mounting_offset, _rng(seed, 1, k))
                        for k, m in enumerate(nominal))
    mech = scenario.model.build_mechanism()
    exact = imu_channels(mech, add_imu_frames(mech, true_mounts), record.q, record.v, record.a,
                         record.seat_position, record.seat_acceleration, g)

    # what the metadata states: the nominal mounting (for the import to estimate), or the
    # rig's calibration of the true one
    stated = nominal
    if imp.mounting_calibrated:
        stated = tuple(perturbed_mount(m, imp.mounting_calibration_deg, imp.mounting_calibration_offset,
                                       _rng(seed, 9, k)) for k, m in enumerate(true_mounts))

    idx = np.arange(0, record.q.shape[0], ratio)  # the Xsens samples
    files, sensor_truth = {}, {}
    for k, (m, m_nominal) in enumerate(zip(true_mounts, nominal)):
        files[m.name], sensor_truth[m.name] = _write_sensor(folder, exact[m.name], m, m_nominal, idx, imp,
                                                            seed, k)
        if imp.mounting_calibrated:
            s = stated[k]
            sensor_truth[m.name].update(
                stated_rotation_deg=np.degrees(s.rotation).tolist(), stated_offset=s.offset.tolist(),
                stated_mounting_error_deg=float(np.degrees(Rotation.from_matrix(
                    s.rotation_matrix.T @ m.rotation_matrix).magnitude())),
                stated_offset_error=float(np.linalg.norm(s.offset - m.offset)))
    cockpit = folder / "cockpit.csv"
    delta = _write_cockpit(cockpit, record, imp, seed)
    metadata = folder / "metadata.toml"
    with atomic_path(metadata) as tmp:
        tmp.write_text(_metadata_text(experiment.scenario, scenario, stated, files, g, imp,
                                      seed, source_name), encoding="utf-8")
    hidden = {"seed": int(seed), "imperfections": imp.as_dict(), "heading_deg": imp.heading_deg,
              "clock_offset": delta, "clock_drift_ppm": imp.clock_drift_ppm,
              "time_offset_true": DAQ_LEAD + delta, "time_offset_nominal": DAQ_LEAD,
              "static_duration": imp.static_duration, "collective_reading_at_rest_deg":
              COLLECTIVE_READING_AT_REST_DEG, "sensors": sensor_truth,
              "law": {"kind": experiment.truth.law.kind, "values": np.asarray(experiment.truth.law.values).tolist()}}
    write_json(folder / "truth.json", hidden)
    return ExportedSet(folder=folder, metadata=metadata, xsens=files, cockpit=cockpit, truth=hidden)


def _checked_export(experiment, imp: Imperfections, folder: Path):
    """The experiment's scenario and the decimation to the Xsens rate, once the export is
    possible (a simulated experiment, a rate the Xsens rate divides, no measured set in
    ``folder``); else :class:`ExperimentFileError`."""
    from .scenario import parse_scenario

    if experiment.truth is None:
        raise ExperimentFileError("export-measured needs a simulated experiment (with its truth); "
                                  f"this one has source {experiment.source!r}")
    scenario = parse_scenario(experiment.scenario, "the experiment's scenario")
    rate = experiment.sample_rate
    ratio = rate / imp.xsens_rate_hz
    if abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
        raise ExperimentFileError(f"the experiment's rate {rate:g} Hz is not a multiple of the Xsens rate "
                                  f"{imp.xsens_rate_hz:g} Hz")
    if (folder / "metadata.toml").exists() or (folder / "truth.json").exists():
        raise ExperimentFileError(f"{folder} already holds a measured set (metadata.toml); "
                                  f"export-measured does not overwrite it, give another folder")
    return scenario, int(round(ratio))


@dataclass(frozen=True)
class _RigRecord:
    """The simulated record with a static interval first (the arm at rest at q0).

    Attributes
    ----------
    time : ndarray of shape (n,)
        s, true time from the Xsens trigger.
    q, v, a : ndarray of shape (n, 8)
        Coordinates (rad), their rates and accelerations.
    seat_position, seat_acceleration : ndarray of shape (n, 3)
        m, m/s^2, world.
    """

    time: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    seat_position: np.ndarray
    seat_acceleration: np.ndarray


def _with_rest(experiment, static_duration: float) -> _RigRecord:
    """The experiment's truth and seat motion after ``static_duration`` s at rest in q0."""
    truth, rate = experiment.truth, experiment.sample_rate
    n_static = int(round(static_duration * rate))
    q = np.vstack([np.repeat(truth.q[:1], n_static, axis=0), truth.q])
    return _RigRecord(time=np.arange(q.shape[0]) / rate, q=q,
                      v=np.vstack([np.zeros((n_static, truth.v.shape[1])), truth.v]),
                      a=np.vstack([np.zeros((n_static, truth.a.shape[1])), truth.a]),
                      seat_position=np.vstack([np.repeat(experiment.seat_position[:1], n_static, axis=0),
                                               experiment.seat_position]),
                      seat_acceleration=np.vstack([np.zeros((n_static, 3)), experiment.seat_acceleration]))


def exported_truth(experiment, imperfections: Imperfections, time: np.ndarray) -> tuple:
    """The simulation's own motion on the time base of its measured set as imported.

    The export puts ``imperfections.static_duration`` s at rest in ``q0`` before the record and
    times everything from the Xsens trigger, which the import keeps as its time base: this
    is what the imported record's motion is scored against (the information limit,
    :func:`pilotdyn.validation.information.motion_bound`).

    Parameters
    ----------
    experiment : Experiment
        The simulated experiment that was exported (with its truth).
    imperfections : Imperfections
        The rig it was exported with (its ``static_duration``).
    time : ndarray of shape (n,)
        s, the imported record's time base.

    Returns
    -------
    q, v : ndarray of shape (n, 8)
        rad and rad/s, linearly interpolated (held at the ends).
    """
    rec = _with_rest(experiment, imperfections.static_duration)
    t = np.asarray(time, dtype=float)

    def on(x):
        return np.column_stack([np.interp(t, rec.time, x[:, j]) for j in range(x.shape[1])])
    return on(rec.q), on(rec.v)


def _rest_samples(imp: Imperfections) -> slice:
    """The Xsens samples of the static interval the fusion filter takes the gyroscope bias from
    (all but its last 0.5 s)."""
    return slice(0, max(2, int((imp.static_duration - 0.5) * imp.xsens_rate_hz)))


def _sensor_output(ch, idx: np.ndarray, imp: Imperfections, seed: int, k: int):
    """What sensor ``k`` of the rig outputs, from its exact channels ``ch``.

    Decimated to the Xsens rate (samples ``idx``), with inertial errors, the sensor's own
    fusion filter (or the exact orientation), a magnetometer in a disturbed field, and its
    lost packets.

    Returns
    -------
    channels : dict of str to ndarray
        ``write_xsens``'s channels (every sample, lost ones included), orientation sensor
        to the ENU global frame (w, x, y, z).
    keep : ndarray of bool of shape (n,)
        The packets received.
    hidden : dict
        ``gyro_bias``, ``acc_bias`` (n, 3), ``heading_error`` (deg), ``orientation_error``
        (n,) rad, ``start`` (the first packet counter).
    """
    fx, nx = imp.xsens_rate_hz, idx.size
    R_WG = global_to_world("ENU", imp.heading_deg)
    R_WS = Rotation.from_quat(ch.orientation[idx][:, [1, 2, 3, 0]]).as_matrix()
    gyro_err, gyro_bias = inertial_errors(
        nx, fx, imp.gyro_noise_density_dps * DEG, imp.gyro_bias_dps * DEG,
        imp.gyro_bias_instability_dps * DEG, imp.bias_time_constant, _rng(seed, 2, k))
    acc_err, acc_bias = inertial_errors(
        nx, fx, imp.acc_noise_density, imp.acc_bias, imp.acc_bias_instability,
        imp.bias_time_constant, _rng(seed, 3, k))
    gyro = ch.angular_velocity[idx] + gyro_err
    acc = ch.specific_force[idx] + acc_err
    if imp.exact_orientation:
        q_WS = ch.orientation[idx]
        heading_error = 0.0
    else:
        heading_error = float(_rng(seed, 4, k).normal(0.0, imp.initial_heading_error_deg))
        R0 = Rotation.from_rotvec([0.0, 0.0, heading_error * DEG]).as_matrix() @ R_WS[0]
        q_WS = fusion_orientation(gyro, acc, fx, R0, imp.fusion_crossover_hz, _rest_samples(imp))
    R_fused = Rotation.from_quat(q_WS[:, [1, 2, 3, 0]]).as_matrix()
    R_GS = np.einsum("ji,njk->nik", R_WG, R_fused)
    q_GS = Rotation.from_matrix(R_GS).as_quat()[:, [3, 0, 1, 2]]
    err = Rotation.from_matrix(np.einsum("nji,njk->nik", R_WS, R_fused)).magnitude()
    field_G = R_WG.T @ (EARTH_FIELD_NWU + STEEL_FIELD_NWU)  # NWU -> world -> G
    R_GS_true = np.einsum("ji,njk->nik", R_WG, R_WS)
    mag = np.einsum("nji,j->ni", R_GS_true, field_G) + _rng(seed, 5, k).normal(0, 0.003, (nx, 3))
    keep = dropped_packets(nx, imp.dropped_packets, _rng(seed, 6, k))
    start = int(_rng(seed, 7, k).integers(0, 65536))
    counter = (start + np.arange(nx)) % 65536
    channels = {"packet_counter": counter, "specific_force": acc, "angular_velocity": gyro,
                "magnetic_field": mag, "orientation": q_GS}
    return channels, keep, {"gyro_bias": gyro_bias, "acc_bias": acc_bias, "heading_error": heading_error,
                            "orientation_error": err, "start": start}


def _write_sensor(folder: Path, ch, mount, nominal, idx: np.ndarray, imp: Imperfections, seed: int, k: int):
    """Write sensor ``k``'s MT Manager 4.x export; its path and what the rig hid of it.

    ``mount`` is the true mounting (``ch`` its exact channels), ``nominal`` the one the
    metadata states.
    """
    channels, keep, hidden = _sensor_output(ch, idx, imp, seed, k)
    path = folder / f"MT_{mount.name}-000_{DEVICE_IDS[mount.name]}.txt"
    write_xsens(path, {key: value[keep] for key, value in channels.items()},
                update_rate_hz=imp.xsens_rate_hz, device_id=DEVICE_IDS[mount.name], layout="mt4")
    err, excited = hidden["orientation_error"], _rest_samples(imp).stop
    rest = max(1, int(round(imp.static_duration * imp.xsens_rate_hz)))
    return path, {
        "segment": mount.segment, "rotation_deg": np.degrees(mount.rotation).tolist(),
        "offset": mount.offset.tolist(),
        "nominal_rotation_deg": np.degrees(nominal.rotation).tolist(),
        "nominal_offset": nominal.offset.tolist(),
        "mounting_error_deg": float(np.degrees(Rotation.from_matrix(
            nominal.rotation_matrix.T @ mount.rotation_matrix).magnitude())),
        "offset_error": float(np.linalg.norm(mount.offset - nominal.offset)),
        "gyro_bias_mean": hidden["gyro_bias"].mean(axis=0).tolist(),
        # over the static interval (what a mean at rest estimates) and over the excitation
        "gyro_bias_rest_mean": hidden["gyro_bias"][:rest].mean(axis=0).tolist(),
        "gyro_bias_excited_mean": hidden["gyro_bias"][rest:].mean(axis=0).tolist(),
        "acc_bias_mean": hidden["acc_bias"].mean(axis=0).tolist(),
        "initial_heading_error_deg": hidden["heading_error"],
        "orientation_error_rms_deg": float(np.degrees(np.sqrt(np.mean(err**2)))),
        "orientation_error_rms_excited_deg": float(np.degrees(np.sqrt(np.mean(err[excited:] ** 2)))),
        "dropped_packets": np.flatnonzero(~keep).tolist(),
        "first_packet_counter": hidden["start"],
    }


def _write_cockpit(path: Path, record: _RigRecord, imp: Imperfections, seed: int) -> float:
    """Write ``cockpit.csv``, the acquisition on its own clock; the clock offset delta, s.

    ``t_daq = DAQ_LEAD + delta + (1 + ppm) tau``: the seat accelerometer (cubic spline
    through the record, white noise) and the collective sensor (Hermite spline of the angle
    and its rate, read from ``COLLECTIVE_READING_AT_REST_DEG`` at rest, noise, quantised).
    """
    rng = _rng(seed, 8)
    delta = float(rng.uniform(-imp.clock_offset, imp.clock_offset)) if imp.clock_offset > 0 else 0.0
    scale = 1.0 + imp.clock_drift_ppm * 1e-6
    fd = imp.daq_rate_hz
    tau, Q, V = record.time, record.q, record.v
    t_end = DAQ_LEAD + delta + scale * tau[-1]
    t_daq = np.arange(int(math.floor(t_end * fd)) + 1) / fd
    tau_d = (t_daq - DAQ_LEAD - delta) / scale
    inside = tau_d >= 0
    seat = np.zeros((t_daq.size, 3))
    coll = np.full(t_daq.size, Q[0, 7])
    seat[inside] = CubicSpline(tau, record.seat_acceleration, axis=0)(tau_d[inside])
    coll[inside] = CubicHermiteSpline(tau, Q[:, 7], V[:, 7])(tau_d[inside])
    seat += rng.normal(0.0, white_sigma(imp.seat_acc_noise_density, fd), seat.shape)
    reading = np.degrees(coll - float(Q[0, 7])) + COLLECTIVE_READING_AT_REST_DEG
    reading = reading + rng.normal(0.0, imp.collective_noise_deg, reading.shape)
    half = imp.collective_range_deg / 2.0
    reading = quantise(reading, imp.collective_bits, -half, half)
    lines = [f"# cockpit acquisition at {fd:g} Hz, own clock (pilotdyn export-measured)",
             "time [s],seat_acc_x [m/s^2],seat_acc_y [m/s^2],seat_acc_z [m/s^2],collective_angle [deg]"]
    body = np.column_stack([np.char.mod("%.6f", t_daq)]
                           + [np.char.mod("%.6e", seat[:, j]) for j in range(3)]
                           + [np.char.mod("%.6f", reading)])
    lines += [",".join(r) for r in body.tolist()]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return delta


def _metadata_text(scenario_text: str, scenario, nominal, files: dict, g: np.ndarray, imp: Imperfections,
                   seed: int, source_name: str) -> str:
    """``metadata.toml`` as the experimenter writes it: nominal values only (the scenario's
    subject, arm and cockpit; the mountings ``nominal`` states (the nominal ones, or a
    calibration's) and the nominal time offset; heading, clock offset and, unless calibrated,
    mounting to be estimated; the rig's sensor specs, not this record's draws)."""
    xsens_rate = imp.xsens_rate_hz
    doc = tomllib.loads(scenario_text)
    gravity = float(np.linalg.norm(g))
    meta = [f"# Measured set written by 'pilotdyn export-measured' (seed {seed}); the import never",
            "# reads truth.json, which holds what the rig hid.",
            f"name = {toml_value((scenario.name or 'experiment') + '-measured')}",
            f"description = {toml_value(f'{source_name or scenario.name} exported as a measured set, seed {seed}')}",
            f"sample_rate = {xsens_rate!r}", "max_gap = 0.05", f"gravity = {gravity!r}", ""]
    for key in ("subject", "arm", "cockpit"):
        if isinstance(doc.get(key), dict) and doc[key]:
            meta += _tables(key, doc[key])
    meta += ["[frame]", 'global = "ENU"          # MT Manager 4.x headers do not name it',
             'heading_deg = "estimate"', ""]
    for m in nominal:
        meta += [f"[sensors.{m.name}]", f'file = "{files[m.name].name}"', f'segment = "{m.segment}"',
                 f"offset = {toml_value([float(x) for x in m.offset])}",
                 f"rotation_deg = {toml_value([float(x) for x in np.degrees(m.rotation)])}",
                 f"time_offset = {DAQ_LEAD!r}       # s, nominal: the trigger", ""]
    meta += ['[seat]', 'file = "cockpit.csv"', "", '[collective]', 'file = "cockpit.csv"', 'zero = "auto"', "",
             '[alignment]', 'static = "auto"',
             ('mounting = "metadata"         # calibrated: the sensors sit as stated above'
              if imp.mounting_calibrated else
              'mounting = "kinematic"        # static interval, then gyroscopes through the mechanism'),
             'clock_offset = "estimate"     # the cockpit clock is not the Xsens one', "",
             "# the rig's sensor specs (datasheet figures, not this record's draws): the chain",
             "# bootstrap of pilotdyn identify simulates them (docs/measured.md)", "[sensor_model]"]
    meta += [f"{k} = {toml_value(v)}" for k, v in imp.as_dict().items() if k not in HIDDEN_SPECS]
    return "\n".join(meta + [""])
