"""First-order propagation of an input's uncertainty through the pipeline (finite differences).

An estimate ``y = f(x)`` (a law's parameters, the impedance...) depends on inputs ``x`` the
record does not fix exactly: the alignment the import estimated (mounting rotation per sensor,
clock offset, gyroscope bias, each with a standard deviation), or the body model. With the
inputs independent and ``sigma_j`` their standard deviations, each is moved by ``+-sigma_j``
and the whole pipeline re-run; the central difference

    d_j = (f(x + sigma_j e_j) - f(x - sigma_j e_j)) / 2            (= S_j sigma_j)

gives the first-order covariance ``S Sigma S^T = sum_j d_j d_j^T``, added to the fit's own
covariance: ``cov_total = cov_fit + S Sigma S^T``. :func:`propagate` is the mechanism (any
pipeline, any input); :func:`alignment_inputs` and :func:`perturb_alignment` are the inputs an
imported record carries (:attr:`pilotdyn.simulation.experiment.Experiment.alignment`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from ..progress import NullBar, progress_bar

__all__ = ["Input", "Propagation", "propagate", "alignment_inputs", "perturb_alignment",
           "propagate_alignment", "propagate_draws", "noise_draw", "propagate_noise", "DOMINATED"]

#: a parameter whose propagated variance exceeds this share of its total is "alignment-dominated"
DOMINATED = 0.5


@dataclass(frozen=True)
class Input:
    """One uncertain input of the pipeline.

    Attributes
    ----------
    name : str
        E.g. ``mounting forearm x``, ``clock offset``, ``gyro bias upper_arm z``.
    group : str
        The family (``mounting``, ``clock``, ``gyro_bias``, ``model``...).
    sigma : float
        One standard deviation, in the input's unit (``unit``).
    unit : str
    target : tuple
        What the perturbation moves (for :func:`perturb_alignment`: sensor and axis).
    """

    name: str
    group: str
    sigma: float
    unit: str
    target: tuple = ()


@dataclass(frozen=True)
class Propagation:
    """Result of :func:`propagate`.

    Attributes
    ----------
    inputs : tuple of Input
    deltas : ndarray of shape (n_inputs, n_y)
        ``d_j``: the change of each output for one standard deviation of input ``j``.
    covariance : ndarray of shape (n_y, n_y)
        ``sum_j d_j d_j^T`` (output units squared).
    """

    inputs: tuple
    deltas: np.ndarray
    covariance: np.ndarray

    @property
    def stderr(self) -> np.ndarray:
        """Shape (n_y,): the propagated standard error of each output."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    def by_group(self) -> dict:
        """{group: ndarray of shape (n_y,)}: the standard error each input family contributes."""
        out = {}
        for inp, d in zip(self.inputs, self.deltas):
            out[inp.group] = out.get(inp.group, 0.0) + d**2
        return {k: np.sqrt(v) for k, v in out.items()}


def propagate(estimate, inputs, progress=None) -> Propagation:
    """Propagate independent input uncertainties through ``estimate`` by central differences.

    Parameters
    ----------
    estimate : callable
        ``estimate(input, delta) -> ndarray of shape (n_y,)``: the pipeline re-run with
        ``input`` moved by ``delta`` (its unit).
    inputs : sequence of Input
        The uncertain inputs (independent; a zero ``sigma`` is skipped).
    progress : tqdm.tqdm or NullBar, optional
        A bar of :func:`pilotdyn.progress.progress_bar`, advanced by one per input (default: none).

    Returns
    -------
    Propagation
    """
    inputs = tuple(i for i in inputs if i.sigma > 0)
    progress = NullBar() if progress is None else progress
    deltas = []
    for inp in inputs:
        plus = np.asarray(estimate(inp, inp.sigma), dtype=float)
        minus = np.asarray(estimate(inp, -inp.sigma), dtype=float)
        deltas.append(0.5 * (plus - minus))
        progress.update(1)
    D = np.array(deltas).reshape(len(inputs), -1)
    return Propagation(inputs=inputs, deltas=D, covariance=D.T @ D)


def propagate_draws(estimate, draws: int, progress=None) -> Propagation:
    """The spread of an estimate over random draws of an input (a parametric bootstrap).

    Parameters
    ----------
    estimate : callable
        ``estimate(b) -> ndarray of shape (n_y,)``: the pipeline re-run on draw ``b``.
    draws : int
        Number of draws (at least 2).
    progress : tqdm.tqdm or NullBar, optional
        A bar of :func:`pilotdyn.progress.progress_bar`, advanced by one per draw (default: none).

    Returns
    -------
    Propagation
        ``deltas`` the draws about their mean over ``sqrt(draws - 1)``, so that
        ``covariance`` is their sample covariance; ``inputs`` empty.
    """
    progress = NullBar() if progress is None else progress
    Y = []
    for b in range(draws):
        Y.append(np.asarray(estimate(b), dtype=float))
        progress.update(1)
    Y = np.array(Y)
    D = (Y - Y.mean(axis=0)) / np.sqrt(max(draws - 1, 1))
    return Propagation(inputs=(), deltas=D, covariance=D.T @ D)


def noise_draw(experiment, seed: int):
    """The record with one more draw of its sensors' noise at rest added.

    White noise of the standard deviation measured at rest (``alignment["noise_at_rest"]``)
    on each gyroscope axis and on the collective angle: what the motion's error from that
    noise is, the estimate's spread over such draws measures (to first order the same as
    the noise already in the record causes).

    Parameters
    ----------
    experiment : Experiment
        An imported record with ``alignment["noise_at_rest"]``.
    seed : int
        Seed of the draw.

    Returns
    -------
    Experiment
    """
    rest = (experiment.alignment or {}).get("noise_at_rest") or {}
    rng = np.random.default_rng(seed)
    imus = dict(experiment.imus)
    for sensor, sd in (rest.get("gyro") or {}).items():
        ch = imus[sensor]
        w = np.asarray(ch.angular_velocity, dtype=float)
        imus[sensor] = replace(ch, angular_velocity=w + rng.standard_normal(w.shape) * np.asarray(sd))
    c = np.asarray(experiment.collective_angle, dtype=float)
    c = c + rng.standard_normal(c.shape) * float(rest.get("collective") or 0.0)
    return replace(experiment, imus=imus, collective_angle=c)


def alignment_inputs(experiment) -> list:
    """The alignment estimates an imported record carries, each with its standard deviation.

    Parameters
    ----------
    experiment : Experiment
        Its ``alignment`` record: ``mounting_covariance_deg2`` (deg^2, (3, 3) per sensor,
        sensor axes: three inputs along its principal axes, sigma the square roots of its
        eigenvalues), else ``mounting_deg`` (deg, applied to each of the mounting rotation's
        three axes: the importer's figure is the largest principal standard deviation),
        ``clock_offset_s`` (s), ``gyro_bias`` (rad/s per sensor axis).

    Returns
    -------
    list of Input
        Empty for a record without an alignment record (a simulated file).
    """
    rec = experiment.alignment or {}
    out = []
    covariances = rec.get("mounting_covariance_deg2") or {}
    for sensor, sd in (rec.get("mounting_deg") or {}).items():
        if sensor in covariances:
            # the covariance's principal axes (largest first): sum_j d_j d_j^T = S C S^T exactly
            lam, vec = np.linalg.eigh(np.asarray(covariances[sensor], dtype=float))
            for j in (2, 1, 0):
                v = vec[:, j] * np.sign(vec[np.argmax(np.abs(vec[:, j])), j])
                out.append(Input(f"mounting {sensor} about ({v[0]:+.3f}, {v[1]:+.3f}, {v[2]:+.3f})", "mounting",
                                 float(np.sqrt(max(lam[j], 0.0))), "deg", (sensor, tuple(float(x) for x in v))))
            continue
        for k, axis in enumerate("xyz"):
            out.append(Input(f"mounting {sensor} {axis}", "mounting", float(sd), "deg", (sensor, k)))
    if rec.get("clock_offset_s"):
        out.append(Input("clock offset", "clock", float(rec["clock_offset_s"]), "s"))
    for sensor, sds in (rec.get("gyro_bias") or {}).items():
        for k, (axis, sd) in enumerate(zip("xyz", sds)):
            out.append(Input(f"gyro bias {sensor} {axis}", "gyro_bias", float(sd), "rad/s", (sensor, k)))
    return out


def perturb_alignment(experiment, inp: Input, delta: float):
    """The record as it would be with one alignment estimate moved by ``delta``.

    Parameters
    ----------
    experiment : Experiment
    inp : Input
        From :func:`alignment_inputs`.
    delta : float
        In the input's unit: deg (a rotation of the mounting about ``target[1]``, a sensor
        axis index or a unit vector in sensor axes, applied on the sensor side), s (the cockpit channels, seat acceleration
        and collective angle, read ``delta`` later: linear interpolation, ends held) or rad/s
        (added to the gyroscope's axis).

    Returns
    -------
    Experiment
    """
    if inp.group == "mounting":
        sensor, axis = inp.target
        rv = np.radians(delta) * (np.eye(3)[axis] if isinstance(axis, int) else np.asarray(axis, dtype=float))
        mounts = tuple(replace(m, rotation=(Rotation.from_rotvec(m.rotation) * Rotation.from_rotvec(rv)).as_rotvec())
                       if m.name == sensor else m for m in experiment.mounts)
        return replace(experiment, mounts=mounts)
    if inp.group == "clock":
        t = experiment.time

        def shift(x):
            x = np.asarray(x, dtype=float)
            if x.ndim == 1:
                return np.interp(t + delta, t, x)
            return np.column_stack([np.interp(t + delta, t, x[:, j]) for j in range(x.shape[1])])

        return replace(experiment, seat_acceleration=shift(experiment.seat_acceleration),
                       seat_position=shift(experiment.seat_position),
                       collective_angle=shift(experiment.collective_angle))
    if inp.group == "gyro_bias":
        sensor, k = inp.target
        ch = experiment.imus[sensor]
        w = np.array(ch.angular_velocity, dtype=float)
        w[:, k] += delta
        imus = dict(experiment.imus)
        imus[sensor] = replace(ch, angular_velocity=w)
        return replace(experiment, imus=imus)
    raise ValueError(f"unknown alignment input group {inp.group!r}")


def propagate_alignment(mechanism, experiment, route, law: str, gravity, overrides=None,
                        progress=None, inertia=None) -> Propagation:
    """The alignment's share of a law's standard errors: motion and identification re-run.

    Parameters
    ----------
    mechanism : Mechanism
    experiment : Experiment
        An imported record (its ``alignment`` record gives the inputs, :func:`alignment_inputs`).
    route : Route
        The route of the identification (:func:`pilotdyn.estimation.route.choose_route`);
        each perturbed record takes the same motion and method.
    law : str
        The law identified.
    gravity : ndarray of shape (3,)
        m/s^2, world.
    overrides : dict, optional
        ``K_c`` groups given explicitly (``--w-*``).
    progress : bool, optional
        A progress bar over the inputs (default: on a terminal).
    inertia : float or ndarray of shape (10,), optional
        The prior of ``--inertia estimate`` that the record's own fit used
        (:func:`pilotdyn.estimation.identification.identify_power_balance`): every re-run fits
        the law with the body's inertial factors in the same way, so that the propagated part is
        that of the reported estimate. None (the default): the nominal body, as that fit.

    Returns
    -------
    Propagation
        Outputs: the law's parameter values (its units), in the law's order.
    """
    from .identification import METHODS
    from .route import route_motion

    inputs = alignment_inputs(experiment)

    def estimate(inp, delta):
        exp = perturb_alignment(experiment, inp, delta)
        motion = route_motion(mechanism, exp, route, gravity, overrides, progress=False)
        return METHODS[route.method](mechanism, motion, law, gravity, inertia=inertia).law.values

    with progress_bar(len(inputs), progress, desc="alignment uncertainty", unit="input") as bar:
        return propagate(estimate, inputs, progress=bar)


def propagate_noise(mechanism, experiment, route, law: str, gravity, draws: int = 10, overrides=None,
                    progress=None, inertia=None) -> Propagation:
    """The sensor noise's share of a law's standard errors, through the motion.

    The fit's standard error sees the power-balance residual only, not the error the
    gyroscopes' and collective's noise puts into the reconstructed motion (the regressor):
    ``draws`` records with one more draw of the noise at rest (:func:`noise_draw`) are
    identified along the same route and their spread taken (:func:`propagate_draws`).

    Parameters
    ----------
    mechanism : Mechanism
    experiment : Experiment
        An imported record with ``alignment["noise_at_rest"]``.
    route : Route
    law : str
    gravity : ndarray of shape (3,)
        m/s^2, world.
    draws : int
        Noise draws (seeds 0..draws-1: the result is reproducible).
    overrides : dict, optional
        ``K_c`` groups given explicitly.
    progress : bool, optional
        A progress bar over the draws (default: on a terminal).
    inertia : float or ndarray of shape (10,), optional
        The record's own fit's prior of ``--inertia estimate``, each draw fitted with it (as in
        :func:`propagate_alignment`); None: the nominal body.

    Returns
    -------
    Propagation
    """
    from .identification import METHODS
    from .route import route_motion

    def estimate(b):
        motion = route_motion(mechanism, noise_draw(experiment, b), route, gravity, overrides, progress=False)
        return METHODS[route.method](mechanism, motion, law, gravity, inertia=inertia).law.values

    with progress_bar(draws, progress, desc="sensor-noise draws", unit="draw") as bar:
        return propagate_draws(estimate, draws, progress=bar)
