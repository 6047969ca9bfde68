"""Weights ``K_c`` of the kinematic reconstruction (paper Eq. 9) from what a record says.

* :func:`noise_weights`: the inverse variances of a known noise level, per sensor and axis
  (simulated files, whose ``noise`` attribute records the level and the noisy channels);
* :func:`residual_weights`: for measured files (no noise record), one weight per group of
  driving constraints from the residuals of a first reconstruction, then the reconstruction
  redone with them.

``pilotdyn identify`` picks between them (:mod:`pilotdyn.estimation.route`). Figures:
``docs/noise-study.md`` ("Weights K_c") and ``docs/identification.md`` ("The plain command").
"""

from __future__ import annotations

import numpy as np

from ..errors import ExperimentFileError
from ..simulation.noise import orientation_deviation, resolve_noise_level
from .reconstruction import ReconstructionWeights, reconstruct

__all__ = ["noise_weights", "residual_weights"]

#: groups of driving constraints whose residual RMS sets a weight (Motion.fit_rms keys)
RESIDUAL_GROUPS = ("collective", "position", "orientation", "angular_velocity", "acceleration")


def noise_weights(experiment, epsilon, per_axis: bool = True) -> ReconstructionWeights:
    """Inverse-variance weights ``K_c`` of the reconstruction for a noise level.

    The noise of ``pilotdyn.simulation.noise`` on a component of RMS-about-mean ``σ`` is a bias of
    variance ``(ε σ)²`` plus a random part of variance ``(ε σ)²``: its mean square is
    ``2 ε² σ²``, and each weight is its inverse:

    * position: per sensor and world axis; the residual is the sensor position relative to
      the seat, so the variances of ``imu/<name>/position`` and ``seat/position`` add;
    * orientation: per sensor and world axis of the deviation from the mean orientation
      (the σ of :func:`pilotdyn.simulation.noise.add_orientation_noise`);
    * angular velocity and specific force: per sensor and sensor axis; the seat
      accelerometer per world axis (``seat_acceleration``), which the reconstruction adds to
      the accelerometers' covariance in the relative acceleration;
    * collective: one number.

    Since ``ε`` is the same on every channel and a channel's noise scales with its own σ, a
    component that barely moves (a lateral axis under heave) is measured far better than the
    others, and per-axis weights let the inversion lean on it. A variance below 1e-6 of its
    group's largest is raised to that floor (a constant channel carries no noise at all, but
    an infinite weight would make the inversion singular).

    σ is computed from the channels given (the noisy ones in practice: ``sqrt(1 + 2ε²)`` of
    the exact σ at most, 2 % at ``high``). When the experiment's noise record lists the noisy
    channels (:func:`pilotdyn.simulation.experiment.apply_measurement_noise`), a channel left exact is
    weighted as if its noise were 1000 times smaller (variance times 1e-6).

    Parameters
    ----------
    experiment : Experiment
    epsilon : float or str
        Noise level (:func:`pilotdyn.simulation.noise.resolve_noise_level`); ``0`` gives the defaults.
    per_axis : bool
        False gives one weight per group: the inverse of the group's mean variance (the
        weights of this project before 2026-12-15, kept for comparison).

    Returns
    -------
    ReconstructionWeights
        1/m², 1/rad², 1/rad², (s/rad)², (s²/m)².
    """
    eps = resolve_noise_level(epsilon)
    if eps == 0.0:
        return ReconstructionWeights()

    def var(x):
        x = np.asarray(x, dtype=float).reshape(x.shape[0], -1)
        return np.mean((x - x.mean(axis=0)) ** 2, axis=0)

    def orientation_var(quat):
        q = np.asarray(quat, dtype=float)
        return var(orientation_deviation(q / np.linalg.norm(q, axis=1, keepdims=True)))

    names = ("upper_arm", "forearm")
    missing = [n for n in names if n not in experiment.imus]
    if missing:
        raise ExperimentFileError(f"noise weights need the IMU channels of {', '.join(missing)}")
    imus = [experiment.imus[n] for n in names]
    noisy = (experiment.noise or {}).get("channels")

    def exact_scale(channel):
        # a channel the record says was left exact: variance times 1e-6
        return 1.0 if noisy is None or channel in noisy else 1e-6

    seat_pos = var(experiment.seat_position) * exact_scale("seat/position")
    seat_acc = var(experiment.seat_acceleration) * exact_scale("seat/acceleration")
    groups = {"position": np.array([var(m.position) * exact_scale(f"imu/{n}/position") + seat_pos
                                    for n, m in zip(names, imus)]),
              "orientation": np.array([orientation_var(m.orientation) * exact_scale(f"imu/{n}/orientation")
                                       for n, m in zip(names, imus)]),
              "angular_velocity": np.array([var(m.angular_velocity) * exact_scale(f"imu/{n}/angular_velocity")
                                            for n, m in zip(names, imus)]),
              "acceleration": np.array([var(m.specific_force) * exact_scale(f"imu/{n}/specific_force")
                                        for n, m in zip(names, imus)])}
    coll = float(var(experiment.collective_angle)[0]) * exact_scale("collective/angle")
    tiny = np.finfo(float).tiny

    def inverse(v):
        return 1.0 / np.maximum(2.0 * eps**2 * v, tiny)

    if not per_axis:
        return ReconstructionWeights(
            position=float(inverse(groups["position"].mean())),
            orientation=float(inverse(groups["orientation"].mean())), collective=float(inverse(coll)),
            angular_velocity=float(inverse(groups["angular_velocity"].mean())),
            acceleration=float(inverse((groups["acceleration"] + seat_acc).mean())))
    floored = {k: np.maximum(v, 1e-6 * v.max()) for k, v in groups.items()}
    seat = np.maximum(seat_acc, 1e-6 * groups["acceleration"].max())
    return ReconstructionWeights(collective=float(inverse(coll)), seat_acceleration=inverse(seat),
                                 **{k: inverse(v) for k, v in floored.items()})


def residual_weights(mechanism, experiment, gravity=None, first: ReconstructionWeights | None = None,
                     keep=(), floor: float = 1e-6):
    """Weights from the residuals of a first reconstruction, and the motion redone with them.

    A measured record says nothing of its noise. The first reconstruction (default weights,
    or ``first``) leaves a residual in each group of driving constraints; its RMS ``s_g`` is
    an estimate of the group's measurement error (an underestimate by the share the fit
    absorbs, about the same for every group), and ``K_c,g = 1 / s_g²`` the group's weight.
    Only the ratios matter: between the collective, the positions and the orientations for
    the coordinates (the gyroscopes alone give the rates, the accelerometers alone the
    accelerations, so their single group weights scale out). A residual below ``floor``
    times the group's signal RMS is raised to it (an exact channel would otherwise get an
    infinite weight).

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective.
    experiment : Experiment
        The measured channels (:func:`pilotdyn.estimation.reconstruction.reconstruct`).
    gravity : ndarray of shape (3,), optional
        m/s^2, world frame; default ``(0, 0, -9.80665)``.
    first : ReconstructionWeights, optional
        Weights of the first pass; default ``ReconstructionWeights()``.
    keep : iterable of str
        Groups whose weight is kept as in ``first`` (given by the user, or the near-zero
        weight of imported positions).
    floor : float
        Smallest residual RMS, relative to the group's signal RMS.

    Returns
    -------
    weights : ReconstructionWeights
        1/rad², 1/m², 1/rad², (s/rad)², (s²/m)² (collective, positions, orientations,
        gyroscopes, accelerometers); the joint spring and the seat accelerometer as ``first``.
    motion : Motion
        The reconstruction with ``weights``.
    """
    first = first or ReconstructionWeights()
    m0 = reconstruct(mechanism, experiment, first, gravity=gravity, progress=False)
    scale = _signal_rms(experiment)
    w = {}
    for g in RESIDUAL_GROUPS:
        if g in keep:
            continue
        s = max(float(m0.fit_rms[g]), floor * scale[g], np.finfo(float).tiny ** 0.25)
        w[g] = 1.0 / s**2
    from dataclasses import replace

    weights = replace(first, **w)
    return weights, reconstruct(mechanism, experiment, weights, gravity=gravity)


def _signal_rms(experiment) -> dict:
    """RMS about the mean of each group's measured signal (rad, m, rad, rad/s, m/s^2)."""
    from scipy.spatial.transform import Rotation

    def rms(x):
        x = np.asarray(x, dtype=float)
        return float(np.sqrt(np.mean((x - x.mean(axis=0)) ** 2)))

    imus = list(experiment.imus.values())
    rot = [Rotation.from_quat(m.orientation[:, [1, 2, 3, 0]]) for m in imus]
    return {"collective": rms(experiment.collective_angle),
            "position": max(rms(m.position - experiment.seat_position) for m in imus),
            "orientation": max(rms((r * r.mean().inv()).as_rotvec()) for r in rot),
            "angular_velocity": max(rms(m.angular_velocity) for m in imus),
            "acceleration": max(rms(m.specific_force) for m in imus)}
