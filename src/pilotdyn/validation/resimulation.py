"""Validation of an identified law (paper Section 4.1, Figs. 8-9, Tables 7, 10, 13, 15, 17).

1. **Re-simulation**: the experiment is simulated again with the identified law, driven by
   the *measured* seat motion (:func:`pilotdyn.simulation.experiment.measured_seat_motion`), with the
   law's own preload; its collective rotation is compared with the measured one by the fit
   ``100 (1 - ||y - ŷ|| / ||y - ȳ||)``. A run that diverges or loses its closure is reported
   as such (``diverged``, ``reason``), never as numbers.
2. **Subspace poles**: N4SID models (:mod:`pilotdyn.validation.subspace`) from the seat
   acceleration of every excited axis (one input per axis: a MIMO model on multi-axis
   records) to the collective rotation, for the measured and the re-simulated responses.
   The record is decimated to its excited band first (long records stay cheap and well
   conditioned), the order is chosen from the Hankel singular values and each pole is
   checked across orders and for stability (:func:`identify_modes`).
3. **Feedthrough frequency response**: from the seat acceleration of each excited axis to
   the collective rotation, estimated from the data (Welch, multiple-input H1 when several
   axes are excited) and given by the identified law's linearised mechanism
   (:mod:`pilotdyn.model.linearization`, per axis), exported as a continuous state space
   (A, B, C, D) with one input per excited axis.

The first ``trim`` seconds (the excitation's start-up) are left out of fit, poles and FRF.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

from ..checks import check_gravity
from ..errors import PilotdynError, SimulationError
from ..model.laws import JointLaw
from ..model.linearization import linearize
from ..model.mechanism import Mechanism
from ..simulation.experiment import (
    Experiment,
    measured_seat_motion,
    simulate,
    stable_substeps,
)
from .subspace import fit_percent, frequency_response_h1, identify_modes

__all__ = ["Validation", "validate", "poles_of_response", "modes_of_response", "excited_axes",
           "band_edge", "MAX_SUBSTEPS", "load_feedthrough", "AXES"]

MAX_SUBSTEPS = 64  # beyond this an identified law is reported as not re-simulable
MAX_EXCURSION = 1.0  # rad: a re-simulated joint turning further has collapsed, not vibrated
AXES = ("x", "y", "z")
EXCITED_FRACTION = 0.1  # an axis whose seat acceleration RMS is below this share of the largest is not excited
BAND_FRACTION = 0.99    # the band of interest ends where this share of the seat acceleration's power lies below


@dataclass(frozen=True)
class Validation:
    """Everything a validation found.

    Attributes
    ----------
    time : ndarray of shape (n,)
        s.
    measured : ndarray of shape (n,)
        rad, measured collective rotation.
    resimulated : ndarray of shape (n,) or None
        rad, re-simulated with the identified law (None if the run diverged).
    fit_percent : float or None
    diverged : bool
    reason : str
    axes : tuple of str
        The excited seat axes (world ``x``, ``y``, ``z``), the inputs of the subspace
        models and of the frequency responses.
    poles : dict
        ``measured``, ``identified`` (N4SID of the re-simulated response) and, with the
        truth, ``imposed`` (N4SID of a re-simulation with the imposed law); lists of
        :class:`~pilotdyn.model.linearization.Mode` with their ``stable_across_orders``
        check.
    subspace : dict
        Per entry of ``poles``: the model order, how it was chosen, the normalised
        singular values, the decimation and rate (``ModalIdentification.to_dict``).
    linear_modes : dict
        Modes of the linearised mechanism (lists of :class:`~pilotdyn.model.linearization.Mode`):
        ``identified`` and (with the truth) ``imposed``.
    frequency_hz : ndarray of shape (n_f,)
        Hz.
    frf_data : ndarray of shape (n_f, n_axes), complex
        Welch/H1 estimate from the seat acceleration of each excited axis to the collective
        rotation (multiple-input H1 when several), rad per m/s^2.
    coherence : ndarray of shape (n_f,)
        (Multiple) coherence of ``frf_data``.
    frf_model : ndarray of shape (n_f, n_axes), complex, or None
        The identified law's linearised mechanism, per axis, rad per m/s^2.
    state_space : dict
        Continuous A, B, C, D of the identified feedthrough model (one input per excited
        axis) and their meaning.
    """

    time: np.ndarray
    measured: np.ndarray
    resimulated: np.ndarray | None
    fit_percent: float | None
    diverged: bool
    reason: str
    axes: tuple
    poles: dict
    subspace: dict
    linear_modes: dict
    frequency_hz: np.ndarray
    frf_data: np.ndarray
    coherence: np.ndarray
    frf_model: np.ndarray | None
    state_space: dict | None

    def inputs_note(self) -> str:
        """One sentence: which seat axes are the inputs, and what that leaves out."""
        used = ", ".join(self.axes)
        left = [a for a in AXES if a not in self.axes]
        text = (f"inputs: seat acceleration {used} ({'one input' if len(self.axes) == 1 else 'MIMO'}"
                f" N4SID and {'H1' if len(self.axes) == 1 else 'multiple-input H1'} per axis)")
        if left:
            text += (f"; axis {', '.join(left)} left out (seat acceleration RMS below "
                     f"{EXCITED_FRACTION:.0%} of the largest axis: not excited)")
        return text

    def summary(self) -> str:
        """Screen summary: inputs, fit, then per model its order and poles (flags ``*`` not
        stable across orders, ``!`` unstable) beside the linearised mechanism's modes."""
        lines = [self.inputs_note()]
        if self.fit_percent is not None:
            lines.append(f"fit {self.fit_percent:.3f} %")
        for name, poles in self.poles.items():
            sub = self.subspace.get(name, {})
            text = ", ".join(f"{p.frequency_hz:.3f} Hz/{p.damping_ratio:.3f}{p.flags()}" for p in poles)
            lines.append(f"poles {name} (order {sub.get('order', '?')}, {sub.get('order_source', '')}): {text}")
        for name, modes in self.linear_modes.items():
            lines.append(f"linearised mechanism, {name} law: "
                         + ", ".join(f"{m.frequency_hz:.3f} Hz/{m.damping_ratio:.3f}" for m in modes))
        lines.append("(frequency/damping ratio; * = not stable across model orders, ! = unstable: "
                     "properties of the fitted model, not modes of the arm)")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """``validation.json`` (``docs/validation.md``, "Outputs")."""
        def plist(modes):
            return [m.to_dict() for m in modes]

        out = {"fit_percent": self.fit_percent, "diverged": self.diverged, "reason": self.reason,
               "inputs": [f"seat_acceleration_{a}" for a in self.axes], "inputs_note": self.inputs_note(),
               "poles": {k: plist(v) for k, v in self.poles.items()},
               "subspace": self.subspace,
               "linear_modes": {k: plist(v) for k, v in self.linear_modes.items()}}
        if self.state_space is not None:
            out["state_space"] = self.state_space
        return out


def excited_axes(seat_acceleration: np.ndarray) -> tuple:
    """Indices of the excited seat axes: acceleration RMS at least 10 % of the largest axis's.

    Parameters
    ----------
    seat_acceleration : ndarray of shape (n, 3)
        m/s^2, world frame.

    Returns
    -------
    tuple of int
        Among 0, 1, 2 (x, y, z), increasing.
    """
    a = np.asarray(seat_acceleration, dtype=float)
    rms = a.std(axis=0)
    if not np.any(rms > 0):
        raise PilotdynError("the seat acceleration is constant: the record has no excitation")
    return tuple(int(j) for j in np.flatnonzero(rms >= EXCITED_FRACTION * rms.max()))


def band_edge(seat_acceleration: np.ndarray, sample_rate: float) -> float:
    """Upper edge of the excited band: 99 % of the seat acceleration's power lies below it.

    Parameters
    ----------
    seat_acceleration : ndarray of shape (n,) or (n, m)
        m/s^2 (the excited axes).
    sample_rate : float
        Hz.

    Returns
    -------
    float
        Hz (Welch spectrum, 2 s segments or 4 segments of the record, whichever is shorter).
    """
    a = np.asarray(seat_acceleration, dtype=float).reshape(len(seat_acceleration), -1)
    nperseg = int(min(2 * sample_rate, max(a.shape[0] // 4, 16)))
    f, P = scipy.signal.welch(a, fs=sample_rate, nperseg=nperseg, axis=0)
    c = np.cumsum(P.sum(axis=1))
    return float(max(f[min(np.searchsorted(c, BAND_FRACTION * c[-1]), f.size - 1)], f[1]))


def modes_of_response(seat_acceleration: np.ndarray, collective: np.ndarray, sample_rate: float,
                      order: int | None = None, f_max_hz: float | None = None):
    """N4SID modes from the seat acceleration of the excited axes to the collective rotation.

    The record is decimated to the excited band (:func:`band_edge`, at least 4 times its
    upper edge) and the order chosen from the Hankel singular values, each pole checked
    across orders (:func:`pilotdyn.validation.subspace.identify_modes`).

    Parameters
    ----------
    seat_acceleration : ndarray of shape (n,) or (n, m)
        m/s^2, world frame: one column per excited axis.
    collective : ndarray of shape (n,)
        rad, collective rotation about its hinge, positive up, at the same instants.
    sample_rate : float
        Hz, uniform.
    order : int, optional
        Number of states; default chosen from the data.
    f_max_hz : float, optional
        Hz, upper edge of the band of interest; default :func:`band_edge`.

    Returns
    -------
    ModalIdentification
    """
    if f_max_hz is None:
        f_max_hz = band_edge(seat_acceleration, sample_rate)
    return identify_modes(seat_acceleration, collective, sample_rate, f_max_hz=f_max_hz, order=order)


def poles_of_response(seat_acceleration: np.ndarray, collective: np.ndarray, sample_rate: float,
                      order: int | None = None) -> list[tuple[float, float]]:
    """Poles of :func:`modes_of_response` as ``(frequency_hz, damping_ratio)`` pairs.

    Parameters
    ----------
    seat_acceleration : ndarray of shape (n,) or (n, m)
        m/s^2, world frame, excited axes.
    collective : ndarray of shape (n,)
        rad, collective rotation about its hinge, positive up, at the same instants.
    sample_rate : float
        Hz, uniform.
    order : int, optional
        Number of states; default chosen from the Hankel singular values.

    Returns
    -------
    list of (float, float)
        ``(frequency_hz, damping_ratio)`` per mode, sorted by frequency.
    """
    ident = modes_of_response(seat_acceleration, collective, sample_rate, order=order)
    return [(p.frequency_hz, p.damping_ratio) for p in ident.poles]


def _resimulate(mechanism, law, experiment, gravity, progress):
    return simulate(mechanism, law, measured_seat_motion(experiment), experiment.mounts,
                    duration=float(experiment.time[-1] - experiment.time[0]),
                    sample_rate=experiment.sample_rate, gravity=gravity, preload="law",
                    progress=progress)


def validate(mechanism: Mechanism, experiment: Experiment, law: JointLaw, gravity: np.ndarray,
             imposed: JointLaw | None = None, trim: float = 1.0, progress=None,
             resimulate_imposed: bool = True) -> Validation:
    """Validate an identified law against an experiment.

    Parameters
    ----------
    mechanism : Mechanism
    experiment : Experiment
    law : JointLaw
        Identified law (its preload is used as identified).
    gravity : ndarray of shape (3,)
        m/s^2, world frame (``(0, 0, -9.80665)`` or zero), as the experiment declares it.
    imposed : JointLaw, optional
        The truth, when known: its re-simulation and linearisation are reported too.
    trim : float
        s, start-up left out of fit, poles and frequency response.
    progress : bool, optional
        Progress bars of the re-simulations on standard error (default: when it is a
        terminal).
    resimulate_imposed : bool
        With ``imposed``, also re-simulate the imposed law through the same path (measured
        seat motion, interpolated), so that ``imposed`` and ``identified`` poles differ only
        by the law; without it the ``measured`` poles stand for the imposed ones.
    """
    gravity = check_gravity(gravity)
    keep = experiment.time >= experiment.time[0] + trim
    y = experiment.collective_angle
    fs = experiment.sample_rate
    axes = excited_axes(experiment.seat_acceleration[keep])
    u = experiment.seat_acceleration[keep][:, list(axes)]
    f_max = band_edge(u, fs)
    n_keep = int(keep.sum())
    # one input: segments of half the record, to resolve the light first mode; several: at
    # least m + 1 segments, so that the cross-spectral matrix of the inputs is invertible
    n_seg = 2 if len(axes) == 1 else len(axes) + 1
    nperseg = 2 ** int(np.floor(np.log2(max(n_keep // n_seg, 16))))
    nperseg = min(nperseg, 2 ** int(np.ceil(np.log2(60.0 * fs))))  # at most ~60 s: 0.017 Hz or finer
    est = frequency_response_h1(u if len(axes) > 1 else u[:, 0], y[keep], fs, nperseg=nperseg)
    frf_data = est.response.reshape(est.frequency_hz.size, -1)
    subspace = {}
    poles = {}

    def n4sid(name, response):
        ident = modes_of_response(u, response[keep], fs, f_max_hz=f_max)
        poles[name] = list(ident.poles)
        subspace[name] = ident.to_dict()

    n4sid("measured", y)
    linear_modes = {}
    if imposed is not None and resimulate_imposed:
        try:
            ref = _resimulate(mechanism, imposed, experiment, gravity, progress)
            n4sid("imposed", ref.collective_angle)
        except PilotdynError:
            pass
    if imposed is not None:
        linear_modes["imposed"] = linearize(mechanism, imposed, gravity).modes()
    lin = linearize(mechanism, law, gravity, preload="law")
    try:
        growth = np.linalg.eigvals(lin.A).real.max()
        if growth > 1e-6:
            raise SimulationError(
                f"the identified law makes the initial configuration unstable (a pole of the "
                f"linearised mechanism at +{growth:.3g} 1/s): the arm would collapse")
        needed = stable_substeps(mechanism, law, gravity, fs, max_step=np.inf)
        if needed > MAX_SUBSTEPS:
            raise SimulationError(
                f"the identified law is too stiff to re-simulate: RK4 would need {needed} steps "
                f"per sample (fastest pole of the linearised mechanism beyond {2 * fs * MAX_SUBSTEPS:.0f} 1/s)")
        resim = _resimulate(mechanism, law, experiment, gravity, progress)
        reach = float(np.abs(resim.truth.q[:, :6]).max())
        if reach > MAX_EXCURSION:
            raise SimulationError(f"the re-simulated arm left the neighbourhood of its initial "
                                  f"configuration (a joint turned by {reach:.2f} rad)")
    except PilotdynError as exc:
        return Validation(time=experiment.time, measured=y, resimulated=None, fit_percent=None,
                          diverged=True, reason=str(exc), axes=tuple(AXES[j] for j in axes),
                          poles=poles, subspace=subspace, linear_modes=linear_modes,
                          frequency_hz=est.frequency_hz, frf_data=frf_data,
                          coherence=est.coherence, frf_model=None, state_space=None)
    yh = resim.collective_angle
    n4sid("identified", yh)
    linear_modes["identified"] = lin.modes()
    A, _, C, _ = lin.feedthrough()
    B = lin.B[:, list(axes)]
    names = [AXES[j] for j in axes]
    state_space = {"A": A.tolist(), "B": B.tolist(), "C": C.tolist(), "D": np.zeros((1, len(axes))).tolist(),
                   "time": "continuous", "state": "independent coordinates z and their rates "
                   f"(coordinates {list(lin.independent)} of the mechanism)",
                   "input": ", ".join(f"seat acceleration {a}" for a in names) + ", m/s^2 (world frame)",
                   "inputs": [f"seat_acceleration_{a}" for a in names],
                   "output": "collective rotation about its hinge, rad (positive up)"}
    frf_model = np.column_stack([lin.frequency_response(est.frequency_hz, axis=j) for j in axes])
    return Validation(time=experiment.time, measured=y, resimulated=yh,
                      fit_percent=float(fit_percent(y[keep], yh[keep])), diverged=False, reason="",
                      axes=tuple(names), poles=poles, subspace=subspace, linear_modes=linear_modes,
                      frequency_hz=est.frequency_hz, frf_data=frf_data, coherence=est.coherence,
                      frf_model=frf_model, state_space=state_space)



def load_feedthrough(path):
    """The feedthrough model written by ``pilotdyn validate`` (``feedthrough.json``).

    Returns a ``control.StateSpace`` (continuous time, inputs the seat acceleration of each
    excited axis in m/s^2, named in the file's ``inputs``; output collective rotation in
    rad) when python-control is installed, else the tuple ``(A, B, C, D)`` of arrays.

    Parameters
    ----------
    path : str or os.PathLike
        The JSON file (keys ``A``, ``B``, ``C``, ``D``).

    Returns
    -------
    control.StateSpace or tuple of ndarray
        State ``[z, ż]``: the two independent coordinates and their rates (rad, rad/s);
        ``A`` (4, 4), ``B`` (4, m), ``C`` (1, 4), ``D`` (1, m), m the excited axes.
    """
    import json

    with open(path, encoding="utf-8") as f:
        d = json.load(f)
    A, B, C, D = (np.array(d[k], dtype=float) for k in ("A", "B", "C", "D"))
    try:
        import control
    except ImportError:
        return A, B, C, D
    inputs = d.get("inputs", ["seat_acceleration_z"])
    return control.ss(A, B, C, D, inputs=inputs, outputs=["collective_angle"])
