"""Error models of a real vibration-test rig (issue 17): what an Xsens MTx and a cockpit
acquisition do to the exact channels of a simulated experiment.

Each model is one plain function whose statistics ``tests/test_simulation_sensor_errors.py`` checks:

* :func:`inertial_errors` -- white noise of a given density plus a constant (turn-on) bias
  and a first-order Gauss-Markov bias instability, per axis (gyroscope and accelerometer);
* :func:`fusion_orientation` -- the orientation as the sensor's own fusion filter gives it:
  a complementary (Mahony-type) filter run on the noisy gyroscope and accelerometer, with the
  MTx's default cross-over of about 1 Hz, the gyroscope bias estimated at rest, tilt
  corrected by the accelerometer and heading by nothing (magnetometer weight 0, as a
  shaker's steel requires), so the heading drifts with the residual bias and the tilt
  takes the accelerometer's dynamic error;
* :func:`perturbed_mount` -- the mounting a strap really gives: a rotation of random axis
  and an angle up to a bound, an offset of random direction and a length up to a bound;
* :func:`dropped_packets` -- a few isolated lost packets;
* :func:`quantise` -- an ``n``-bit converter over a range.

The figures of :data:`REALISTIC` and where they come from: ``docs/measured.md`` and
``docs/references.md`` (Xsens MTi and MTx User Manual, document MT0100P).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from ..errors import ConfigurationError
from ..model.sensors import ImuMount
from ..schema import BOOLEAN, INTEGER, NUMBER, Field, read_table

__all__ = ["Imperfections", "REALISTIC", "PERFECT", "CALIBRATED_MOUNTING", "imperfections_from_mapping",
           "declared_sensor_model",
           "inertial_errors", "fusion_orientation", "perturbed_mount", "dropped_packets",
           "quantise", "white_sigma", "bias_drift_sd"]

DEG = math.pi / 180.0


@dataclass(frozen=True)
class Imperfections:
    """Every imperfection of the virtual measured test, each settable (SI units unless the
    name says ``_deg``/``_dps``).

    Attributes
    ----------
    gyro_noise_density_dps : float
        deg/s/sqrt(Hz), rate-of-turn white noise (one-sided density).
    gyro_bias_dps : float
        deg/s, standard deviation of the constant turn-on bias of each gyroscope axis.
    gyro_bias_instability_dps : float
        deg/s, standard deviation of the in-run bias drift (Gauss-Markov, correlation time
        ``bias_time_constant``).
    acc_noise_density : float
        m/s^2/sqrt(Hz), accelerometer white noise.
    acc_bias : float
        m/s^2, standard deviation of the constant accelerometer bias per axis.
    acc_bias_instability : float
        m/s^2, in-run accelerometer bias drift (Gauss-Markov).
    bias_time_constant : float
        s, correlation time of both bias drifts.
    fusion_crossover_hz : float
        Hz, cross-over of the fusion filter (MTx "filter gain", default 1: components above
        about 1 Hz from the gyroscopes, below from the accelerometer). 0 disables the tilt
        correction (pure gyroscope integration).
    initial_heading_error_deg : float
        deg, standard deviation of each sensor's initial heading error (the MTx's static
        heading accuracy in a homogeneous field is 1 deg).
    exact_orientation : bool
        True: export the exact orientation instead of the filter's (for studies).
    mounting_rotation_deg : float
        deg, largest angle of the true mounting rotation away from the nominal one.
    mounting_offset : float
        m, largest distance of the true sensor origin from the nominal offset.
    mounting_calibrated : bool
        True: the rig's mounting is calibrated (a jig measured on a coordinate-measuring
        machine, say): the metadata states each sensor's true mounting within
        ``mounting_calibration_deg`` and ``mounting_calibration_offset`` and says
        ``alignment.mounting = "metadata"``; False (default): it states the nominal mounting,
        for the import to estimate.
    mounting_calibration_deg : float
        deg, largest angle between the calibrated (stated) and the true mounting rotation.
    mounting_calibration_offset : float
        m, largest distance between the calibrated (stated) and the true sensor origin.
    xsens_rate_hz : float
        Hz, Xsens output rate (must divide the simulation's rate).
    daq_rate_hz : float
        Hz, cockpit acquisition rate (its own clock).
    clock_offset : float
        s, largest |offset| between the Xsens and the cockpit clocks (uniform draw).
    clock_drift_ppm : float
        Relative rate error of the cockpit clock, parts per million (0: none).
    dropped_packets : int
        Isolated Xsens packets lost per file.
    collective_bits : int
        Bits of the collective sensor's converter (0: not quantised).
    collective_range_deg : float
        deg, full range of the collective sensor.
    collective_noise_deg : float
        deg, RMS white noise of the collective sensor.
    seat_acc_noise_density : float
        m/s^2/sqrt(Hz), seat accelerometer noise.
    static_duration : float
        s, rest in the initial configuration before the excitation starts.
    heading_deg : float
        deg, the lab's compass heading of the cockpit (not written to the metadata, which
        says "estimate").
    """

    gyro_noise_density_dps: float = 0.0
    gyro_bias_dps: float = 0.0
    gyro_bias_instability_dps: float = 0.0
    acc_noise_density: float = 0.0
    acc_bias: float = 0.0
    acc_bias_instability: float = 0.0
    bias_time_constant: float = 60.0
    fusion_crossover_hz: float = 1.0
    initial_heading_error_deg: float = 0.0
    exact_orientation: bool = False
    mounting_rotation_deg: float = 0.0
    mounting_offset: float = 0.0
    mounting_calibrated: bool = False
    mounting_calibration_deg: float = 0.0
    mounting_calibration_offset: float = 0.0
    xsens_rate_hz: float = 100.0
    daq_rate_hz: float = 1000.0
    clock_offset: float = 0.0
    clock_drift_ppm: float = 0.0
    dropped_packets: int = 0
    collective_bits: int = 0
    collective_range_deg: float = 60.0
    collective_noise_deg: float = 0.0
    seat_acc_noise_density: float = 0.0
    static_duration: float = 4.0
    heading_deg: float = 30.0

    def as_dict(self) -> dict:
        """Field name -> value (JSON/TOML ready)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


#: A rig with the MTx and the acquisition of the paper's tests (sources: docs/measured.md).
REALISTIC = Imperfections(
    gyro_noise_density_dps=0.1,        # MT0100P sec. 4.4: MTx default range 1200 deg/s
    gyro_bias_dps=0.5,                 # assumed (issue 17); removed at rest by the filter
    gyro_bias_instability_dps=0.02,    # assumed in-run drift over a 40 s record
    acc_noise_density=0.002,           # MTx, 50 m/s^2 range (issue 17's figure, MT0100P table 1)
    acc_bias=0.02,                     # MTx bias stability (issue 17's figure)
    acc_bias_instability=0.002,        # assumed
    fusion_crossover_hz=1.0,           # MT0100P sec. 2.2.1: default filter gain 1 ~ 1 Hz
    initial_heading_error_deg=1.0,     # MT0100P sec. 4.2: static heading accuracy 1 deg
    mounting_rotation_deg=20.0, mounting_offset=0.03,
    xsens_rate_hz=100.0, daq_rate_hz=1000.0, clock_offset=0.05, dropped_packets=5,
    collective_bits=12, collective_range_deg=60.0, collective_noise_deg=0.005,
    seat_acc_noise_density=1e-4,       # an ICP/MEMS seat accelerometer, ~10 ug/sqrt(Hz)
    static_duration=4.0, heading_deg=30.0)

#: No imperfection but the rig's layout (rates, static interval): the exact channels.
PERFECT = Imperfections(exact_orientation=True)

#: :data:`REALISTIC` with the mounting calibrated to 0.1 deg and 0.25 mm (what the impedance's
#: off-diagonal needs from the accelerometers, docs/measured.md; an assumption about a jig, not
#: a datasheet figure)
CALIBRATED_MOUNTING = replace(REALISTIC, mounting_calibrated=True, mounting_calibration_deg=0.1,
                              mounting_calibration_offset=0.00025)


#: Fields of :class:`Imperfections` that must be > 0 (the rates, and the drift's correlation
#: time, which divides); the other numbers are >= 0.
_POSITIVE_FIELDS = ("xsens_rate_hz", "daq_rate_hz", "bias_time_constant")


def _imperfection_field(name: str, default) -> Field:
    """The schema of one :class:`Imperfections` field, defaulting to ``default``."""
    if isinstance(default, bool):
        return Field(BOOLEAN, default)
    if name in _POSITIVE_FIELDS:
        return Field(NUMBER, default, positive=True)
    return Field(INTEGER if isinstance(default, int) else NUMBER, default, minimum=0)


def imperfections_from_mapping(values: dict, base: Imperfections = REALISTIC,
                               source: str = "imperfections") -> Imperfections:
    """``base`` with the fields that ``values`` gives replaced (e.g. a TOML table).

    The table is read by :func:`pilotdyn.schema.read_table`, so its messages have the form
    of the scenario's: ``SOURCE: field acc_bias must be at least 0, got -1.0``.

    Parameters
    ----------
    values : dict
        Field name -> number (an integer for ``dropped_packets`` and ``collective_bits``,
        true or false for ``exact_orientation``); see :class:`Imperfections`.
    base : Imperfections
        Defaults of the fields not given.
    source : str
        How error messages name the input.

    Returns
    -------
    Imperfections

    Raises
    ------
    ConfigurationError
        Naming ``source`` and the field: unknown field, wrong type (a number that is not
        finite, an integer written as a float), a negative value, a rate or the bias time
        constant not positive.
    """
    schema = {f.name: _imperfection_field(f.name, getattr(base, f.name)) for f in fields(Imperfections)}
    return Imperfections(**read_table(values, "", schema, ConfigurationError, source=source))


def declared_sensor_model(spec: dict | None, source: str = "sensor_model") -> tuple[Imperfections, bool]:
    """The sensor model a measured set declares (its metadata's ``[sensor_model]``), else
    :data:`REALISTIC` (the MTx of the paper's rig).

    Parameters
    ----------
    spec : dict or None
        The ``[sensor_model]`` table (fields of :class:`Imperfections`); None or empty: none.
    source : str
        How error messages name it.

    Returns
    -------
    imperfections : Imperfections
    declared : bool
        False when the default was taken.
    """
    if not spec:
        return REALISTIC, False
    return imperfections_from_mapping(dict(spec), REALISTIC, source), True


def white_sigma(density: float, rate_hz: float) -> float:
    """Standard deviation of white noise of one-sided density ``density`` sampled at
    ``rate_hz`` (bandwidth up to Nyquist): ``density * sqrt(rate_hz / 2)``.

    Parameters
    ----------
    density : float
        unit/sqrt(Hz).
    rate_hz : float
        Hz.

    Returns
    -------
    float
        unit.
    """
    return float(density) * math.sqrt(rate_hz / 2.0)


def bias_drift_sd(instability_sigma: float, time_constant: float, rest: tuple, excitation: tuple) -> float:
    """How far a first-order Gauss-Markov bias moves between its mean at rest and its mean over
    the excitation: the standard deviation of the difference of the two windows' means.

    For a stationary process of variance ``σ²`` and correlation time ``τ`` the mean over a
    window of length ``T`` has variance ``2σ²τ²/T² (T/τ - 1 + e^(-T/τ))``, and the means of two
    disjoint windows ``A`` before ``B``, a gap ``g`` apart, the covariance
    ``σ²τ²/(T_A T_B) (1 - e^(-T_A/τ)) (1 - e^(-T_B/τ)) e^(-g/τ)``.

    Parameters
    ----------
    instability_sigma : float
        unit, the drift's stationary standard deviation (``gyro_bias_instability_dps``...).
    time_constant : float
        s, ``τ`` (``bias_time_constant``).
    rest, excitation : tuple of float
        s, ``(start, end)`` of each window, the rest first (``rest[1] <= excitation[0]``).

    Returns
    -------
    float
        unit.
    """
    s2, tau = float(instability_sigma) ** 2, float(time_constant)
    (a0, a1), (b0, b1) = (float(x) for x in rest), (float(x) for x in excitation)
    if s2 == 0.0:
        return 0.0
    if not (a0 < a1 <= b0 < b1) or tau <= 0:
        raise ValueError(f"bias_drift_sd: windows {rest}, {excitation} not disjoint and in order, or tau {tau} <= 0")

    def window(T):
        x = T / tau
        return 2.0 * s2 * (x - 1.0 + math.exp(-x)) / (x * x)
    ta, tb = a1 - a0, b1 - b0
    cov = s2 * tau * tau / (ta * tb) * (1.0 - math.exp(-ta / tau)) * (1.0 - math.exp(-tb / tau)) * math.exp(-(b0 - a1) / tau)
    return math.sqrt(max(window(ta) + window(tb) - 2.0 * cov, 0.0))


def inertial_errors(n: int, rate_hz: float, noise_density: float, bias_sigma: float,
                    instability_sigma: float, time_constant: float,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Additive error of a 3-axis inertial sensor: white noise + constant bias + drift.

    Parameters
    ----------
    n : int
        Samples.
    rate_hz : float
        Hz, sample rate.
    noise_density : float
        unit/sqrt(Hz), white noise density (sigma = density sqrt(rate/2), :func:`white_sigma`).
    bias_sigma : float
        unit, standard deviation of the constant bias per axis.
    instability_sigma : float
        unit, stationary standard deviation of the first-order Gauss-Markov drift.
    time_constant : float
        s, its correlation time.
    rng : numpy.random.Generator

    Returns
    -------
    error : ndarray of shape (n, 3)
        unit, sensor axes.
    bias : ndarray of shape (n, 3)
        unit, the bias part alone (constant + drift), for the record's truth.
    """
    dt = 1.0 / rate_hz
    white = rng.normal(0.0, white_sigma(noise_density, rate_hz), (n, 3))
    bias = np.broadcast_to(rng.normal(0.0, bias_sigma, 3), (n, 3)).copy()
    if instability_sigma > 0:
        phi = math.exp(-dt / time_constant)
        drive = rng.normal(0.0, instability_sigma * math.sqrt(1.0 - phi * phi), (n, 3))
        drift = np.empty((n, 3))
        drift[0] = rng.normal(0.0, instability_sigma, 3)
        for k in range(1, n):
            drift[k] = phi * drift[k - 1] + drive[k]
        bias += drift
    return white + bias, bias


def _quat_mul(p, q):
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array([pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw])


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def fusion_orientation(gyro: np.ndarray, acc: np.ndarray, rate_hz: float,
                       initial: np.ndarray, crossover_hz: float,
                       rest: slice | None = None) -> np.ndarray:
    """Orientation from a complementary (Mahony-type) filter on gyroscope and accelerometer.

    ``q_{k+1} = q_k (x) exp(dt/2 (w_k - b + K e_k))``, ``e_k = f_k/|f_k| x R_k^T z`` (the
    tilt error between the measured and the predicted up direction, sensor axes),
    ``K = 2 pi crossover_hz`` (eq. of a first-order complementary filter: tilt components
    below the cross-over follow the accelerometer, above it the gyroscope). The gyroscope
    bias ``b`` is the mean rate over ``rest`` (the sensor at rest, as a fusion filter
    estimates it when still); heading has no correction, so it integrates the residual
    bias. The accelerometer's dynamic part (the arm's and seat's accelerations) enters the
    tilt below the cross-over: that is the filter's dynamic error.

    Parameters
    ----------
    gyro : ndarray of shape (n, 3)
        rad/s, sensor axes, as measured (noise and bias).
    acc : ndarray of shape (n, 3)
        m/s^2, specific force, sensor axes, as measured.
    rate_hz : float
        Hz.
    initial : ndarray of shape (3, 3)
        The filter's initial orientation estimate R_WS (sensor to an earth frame, Z up),
        heading error included; its tilt is re-aligned on the accelerometer over ``rest``.
    crossover_hz : float
        Hz; 0 integrates the gyroscope alone.
    rest : slice, optional
        Samples at rest used for the bias and the initial tilt.

    Returns
    -------
    ndarray of shape (n, 4)
        Quaternions (w, x, y, z), sensor to earth frame, sign-continuous.
    """
    n = gyro.shape[0]
    dt = 1.0 / rate_hz
    K = 2.0 * math.pi * crossover_hz
    R0 = np.asarray(initial, dtype=float)
    bias = np.zeros(3)
    if rest is not None and rest.stop - (rest.start or 0) > 1:
        bias = gyro[rest].mean(axis=0)
        up_s = acc[rest].mean(axis=0)
        up_s = up_s / np.linalg.norm(up_s)
        # smallest rotation taking the predicted up (R0^T z) onto the measured one
        pred = R0.T @ np.array([0.0, 0.0, 1.0])
        axis = np.cross(up_s, pred)
        s = np.linalg.norm(axis)
        if s > 1e-12:
            from scipy.spatial.transform import Rotation

            ang = math.atan2(s, float(np.dot(up_s, pred)))
            R0 = R0 @ Rotation.from_rotvec(axis / s * ang).as_matrix()
    q = _quat_from_matrix(R0)
    out = np.empty((n, 4))
    w_meas = gyro - bias
    norms = np.linalg.norm(acc, axis=1)
    for k in range(n):
        out[k] = q
        w, x, y, z = q
        # R^T z: the earth's up in sensor axes
        up = np.array([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])
        omega = w_meas[k].copy()
        if K > 0 and norms[k] > 1e-9:
            omega += K * np.cross(acc[k] / norms[k], up)
        angle = np.linalg.norm(omega) * dt
        if angle > 0:
            axis = omega / np.linalg.norm(omega)
            dq = np.concatenate(([math.cos(angle / 2)], math.sin(angle / 2) * axis))
            q = _quat_mul(q, dq)
            q /= np.linalg.norm(q)
    flip = np.cumprod(np.where(np.sum(out[1:] * out[:-1], axis=1) < 0, -1.0, 1.0))
    out[1:] *= flip[:, None]
    return out


def perturbed_mount(mount: ImuMount, max_rotation_deg: float, max_offset: float,
                    rng: np.random.Generator) -> ImuMount:
    """The mounting a strap gives: ``mount`` turned and shifted at random.

    The extra rotation has a uniformly random axis and an angle uniform in
    ``[0, max_rotation_deg]``, applied in the sensor axes (``R_true = R_nominal R_err``);
    the offset moves in a uniformly random direction by a length uniform in
    ``[0, max_offset]``.

    Parameters
    ----------
    mount : ImuMount
        Nominal mounting (the metadata's).
    max_rotation_deg : float
        deg.
    max_offset : float
        m.
    rng : numpy.random.Generator

    Returns
    -------
    ImuMount
    """
    from scipy.spatial.transform import Rotation

    def direction():
        v = rng.normal(size=3)
        return v / np.linalg.norm(v)

    err = Rotation.from_rotvec(direction() * rng.uniform(0.0, max_rotation_deg) * DEG)
    rot = (Rotation.from_rotvec(mount.rotation) * err).as_rotvec()
    offset = mount.offset + direction() * rng.uniform(0.0, max_offset)
    return ImuMount(mount.name, mount.segment, offset, rot)


def dropped_packets(n: int, count: int, rng: np.random.Generator, margin: int = 10) -> np.ndarray:
    """Mask of the kept rows of a record of ``n`` packets with ``count`` isolated losses.

    Parameters
    ----------
    n : int
        Packets.
    count : int
        Packets lost, never the first or last ``margin`` ones, never two adjacent.
    rng : numpy.random.Generator
    margin : int

    Returns
    -------
    ndarray of shape (n,), bool
    """
    keep = np.ones(n, dtype=bool)
    if count <= 0:
        return keep
    candidates = np.arange(margin, n - margin, 2)
    if candidates.size < count:
        raise ConfigurationError(f"cannot drop {count} packets from a record of {n}")
    keep[rng.choice(candidates, size=count, replace=False)] = False
    return keep


def quantise(x: np.ndarray, bits: int, low: float, high: float) -> np.ndarray:
    """An ``bits``-bit converter over ``[low, high]``: the nearest of ``2**bits`` levels.

    Parameters
    ----------
    x : ndarray
        Any shape, the unit of ``low`` and ``high``.
    bits : int
        0 returns ``x`` unchanged.
    low, high : float
        Range; values outside are clipped (saturation).

    Returns
    -------
    ndarray
        Same shape; step ``(high - low) / (2**bits - 1)``.
    """
    if bits <= 0:
        return np.asarray(x, dtype=float)
    step = (high - low) / (2**bits - 1)
    return low + np.round((np.clip(x, low, high) - low) / step) * step
