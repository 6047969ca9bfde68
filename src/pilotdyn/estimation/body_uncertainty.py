"""The body model's uncertainty propagated into the identification (issue 11, item 3).

The identification uses the segments' masses, centres of mass and inertias, which for a real
pilot come from regressions (de Leva 1996) and are uncertain. The sensitivity ``S`` of the
estimates to each inertial quantity is found by central finite differences **on the
identification**: the estimator is re-run with the body model's quantity scaled by
``1 +- STEP`` (same motion; the kinematic reconstruction does not use the inertias). The
first-order propagation gives the model part of the covariance, ``S Sigma_body S^T``, with
``Sigma_body = diag(FRACTION^2)`` (each quantity's relative standard deviation, independent);
the reported standard error is the total, ``sqrt(stderr_noise^2 + stderr_model^2)``.

Quantities (relative scale factors, as ``[model_error]`` of :mod:`pilotdyn.model.model_error`):
mass, centre of mass (the vector from the joint the segment hangs on) and inertia (about the
centre of mass) of the upper arm, forearm and hand, and the collective's mass (lever and grip
head; its inertia about the hinge scales with it).

The default FRACTION, 0.10, is pilotdyn's assumption for the spread of de Leva's proportional
regressions applied to one person (``docs/model-error.md``, ``docs/references.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..model.mechanism import Mechanism

__all__ = ["GEOMETRY_QUANTITIES", "GeometrySensitivity", "moved_mechanism", "geometry_sensitivity", "BODY_QUANTITIES", "DEFAULT_BODY_UNCERTAINTY", "MODEL_SENSITIVE", "STEP", "BodySensitivity",
           "perturbed_mechanism", "body_sensitivity"]

#: (body, quantity) pairs whose uncertainty is propagated
BODY_QUANTITIES = tuple((s, q) for s in ("upper_arm", "forearm", "hand") for q in ("mass", "com", "inertia")) \
    + (("collective", "mass"),)
#: relative standard deviation of every quantity, pilotdyn's assumption (docs/model-error.md)
DEFAULT_BODY_UNCERTAINTY = 0.10
#: relative step of the central differences (the estimates are linear in mass and inertia and
#: quadratic in the com factor, for which central differences are exact)
STEP = 0.05
#: 95 % half-width of the model part, relative to the value, above which (and when the model
#: part dominates the noise part) a parameter is flagged ``model_sensitive``
MODEL_SENSITIVE = 0.02


def perturbed_mechanism(mechanism: Mechanism, factors: dict) -> Mechanism:
    """A copy of the mechanism with its bodies' inertial parameters scaled.

    Parameters
    ----------
    mechanism : Mechanism
    factors : dict
        ``{(body, quantity): factor}``, keys of :data:`BODY_QUANTITIES`.

    Returns
    -------
    Mechanism
        Same kinematics and closure; a new Pinocchio model.
    """
    from dataclasses import replace

    model = mechanism.model.copy()
    bodies = {}
    for (body, quantity), f in factors.items():
        joints = ([mechanism.body_joints["handle"], mechanism.body_joints["collective"]]
                  if body == "collective" else [mechanism.body_joints[body]])
        for j in joints:
            bodies.setdefault(j, {}).setdefault(quantity, 1.0)
            bodies[j][quantity] *= f
    for j, f in bodies.items():
        Y = model.inertias[j]
        fm = f.get("mass", 1.0)
        # the collective: the mass factor scales the inertia too
        fi = f.get("inertia", 1.0) * (fm if j in (mechanism.body_joints["handle"],
                                                    mechanism.body_joints["collective"]) else 1.0)
        model.inertias[j] = pin.Inertia(Y.mass * fm, Y.lever * f.get("com", 1.0), Y.inertia * fi)
    return replace(mechanism, model=model)


@dataclass(frozen=True)
class BodySensitivity:
    """Sensitivities of the estimates to the body model and the model part of their errors.

    Attributes
    ----------
    quantities : tuple of (str, str)
        (body, quantity) of each column of ``sensitivity``.
    sensitivity : ndarray of shape (n_p, n_b)
        d estimate / d relative factor (parameter units per unit relative change).
    fraction : float
        Declared relative standard deviation of every quantity.
    covariance : ndarray of shape (n_p, n_p)
        ``S Sigma_body S^T`` (parameter units squared).
    """

    quantities: tuple
    sensitivity: np.ndarray
    fraction: float
    covariance: np.ndarray

    @property
    def stderr(self) -> np.ndarray:
        """Model part of each standard error, shape (n_p,)."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    def to_dict(self, labels) -> dict:
        """RESULT.json's ``body_uncertainty``: fraction and each parameter's sensitivity
        (per 1 % of each quantity)."""
        return {"fraction": self.fraction, "step": STEP,
                "quantities": [f"{b}.{q}" for b, q in self.quantities],
                "sensitivity_per_percent": {lab: {f"{b}.{q}": float(0.01 * self.sensitivity[i, j])
                                                  for j, (b, q) in enumerate(self.quantities)}
                                            for i, lab in enumerate(labels)}}


def body_sensitivity(estimate, mechanism: Mechanism, fraction: float,
                     quantities=BODY_QUANTITIES, step: float = STEP) -> BodySensitivity:
    """Central-difference sensitivities of an estimator's output to the body's inertial quantities.

    Parameters
    ----------
    estimate : callable
        ``estimate(mechanism) -> ndarray of shape (n_p,)``: the identification re-run with a
        perturbed mechanism (same motion, law and gravity); with a list of mechanisms,
        ``estimate(list of Mechanism)``.
    mechanism : Mechanism or list of Mechanism
        The nominal one; several (one per record of one subject at several postures): each is
        perturbed by the same factors, the same body in every record.
    fraction : float
        Relative standard deviation of every quantity.
    quantities : sequence of (str, str)
    step : float
        Relative step.

    Returns
    -------
    BodySensitivity
    """
    def moved(factors):
        if isinstance(mechanism, Mechanism):
            return perturbed_mechanism(mechanism, factors)
        return [perturbed_mechanism(m, factors) for m in mechanism]

    cols = []
    for key in quantities:
        up = estimate(moved({key: 1.0 + step}))
        down = estimate(moved({key: 1.0 - step}))
        cols.append((np.asarray(up) - np.asarray(down)) / (2.0 * step))
    S = np.column_stack(cols)
    cov = fraction**2 * (S @ S.T)
    return BodySensitivity(quantities=tuple(quantities), sensitivity=S, fraction=float(fraction), covariance=cov)


#: the cockpit geometry whose uncertainty ``--geometry-uncertainty`` propagates: the shoulder
#: centre (seat frame x, y, z, m) and the grip point along the hand (wrist centre to handle, m)
GEOMETRY_QUANTITIES = (("shoulder", "x"), ("shoulder", "y"), ("shoulder", "z"), ("grip", "offset"))


def moved_mechanism(mechanism: Mechanism, shoulder=(0.0, 0.0, 0.0), grip: float = 0.0) -> Mechanism:
    """The mechanism rebuilt with the shoulder centre and the grip point moved.

    Parameters
    ----------
    mechanism : Mechanism
        pilotdyn's own (it keeps its segments, cockpit and placement).
    shoulder : array_like of shape (3,)
        m, seat frame: added to the shoulder centre.
    grip : float
        m: added to the grip offset (wrist centre to handle point, along the hand).

    Returns
    -------
    Mechanism
        Placed again (:func:`pilotdyn.model.mechanism.build_mechanism`), as ``[model_error]``
        places the true body; inertias those of the segments.

    Raises
    ------
    PilotdynError
        For an arm model without pilotdyn's segments and cockpit (an .osim model).
    """
    from dataclasses import replace

    from ..errors import PilotdynError
    from ..model.mechanism import build_mechanism

    if mechanism.segments is None or mechanism.cockpit is None or mechanism.pose is None:
        raise PilotdynError("--geometry-uncertainty needs pilotdyn's own arm model (a scenario or SUBJECT.toml), "
                            "not an imported .osim model")
    cockpit = replace(mechanism.cockpit, shoulder=np.asarray(mechanism.cockpit.shoulder, dtype=float)
                      + np.asarray(shoulder, dtype=float))
    return build_mechanism(mechanism.segments, cockpit, mechanism.pose.grip_offset + float(grip),
                           mechanism.pose.grip_angle)


@dataclass(frozen=True)
class GeometrySensitivity:
    """Sensitivities of the estimates to the cockpit geometry and its part of their errors.

    Attributes
    ----------
    quantities : tuple of (str, str)
        :data:`GEOMETRY_QUANTITIES`.
    sigma : ndarray of shape (4,)
        m, declared standard deviation of each.
    sensitivity : ndarray of shape (n_p, 4)
        d estimate / d quantity (parameter units per metre), central differences at +-1 sigma.
    covariance : ndarray of shape (n_p, n_p)
        ``S diag(sigma²) Sᵀ``.
    """

    quantities: tuple
    sigma: np.ndarray
    sensitivity: np.ndarray
    covariance: np.ndarray

    @property
    def stderr(self) -> np.ndarray:
        """The geometry's part of each standard error, shape (n_p,)."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    def to_dict(self, labels) -> dict:
        """RESULT.json's ``geometry_uncertainty``: the sigmas and each parameter's sensitivity per cm."""
        return {"method": "first order, central differences at +-1 sigma; the motion reconstructed again with "
                          "each moved model (the kinematics change)",
                "sigma_m": {f"{b}.{q}": float(s) for (b, q), s in zip(self.quantities, self.sigma)},
                "sensitivity_per_cm": {lab: {f"{b}.{q}": float(0.01 * self.sensitivity[i, j])
                                             for j, (b, q) in enumerate(self.quantities)}
                                       for i, lab in enumerate(labels)}}


def geometry_sensitivity(estimate, mechanism: Mechanism, shoulder_sigma: float, grip_sigma: float) -> GeometrySensitivity:
    """Central-difference sensitivities of the estimates to the shoulder centre and the grip point.

    Parameters
    ----------
    estimate : callable
        ``estimate(mechanism) -> ndarray of shape (n_p,)``: the motion reconstructed with the
        moved mechanism and the law identified (the geometry is kinematic: unlike the
        inertias, it changes the motion).
    mechanism : Mechanism
        The nominal one (pilotdyn's).
    shoulder_sigma : float
        m, standard deviation of each coordinate of the shoulder centre.
    grip_sigma : float
        m, standard deviation of the grip offset.

    Returns
    -------
    GeometrySensitivity
    """
    sigma = np.array([shoulder_sigma] * 3 + [grip_sigma], dtype=float)
    cols = []
    for j in range(4):
        if sigma[j] == 0:
            cols.append(np.zeros_like(np.asarray(estimate(mechanism), dtype=float)))
            continue
        d = np.zeros(4)
        d[j] = sigma[j]
        up = estimate(moved_mechanism(mechanism, d[:3], d[3]))
        down = estimate(moved_mechanism(mechanism, -d[:3], -d[3]))
        cols.append((np.asarray(up) - np.asarray(down)) / (2.0 * sigma[j]))
    S = np.column_stack(cols)
    return GeometrySensitivity(quantities=GEOMETRY_QUANTITIES, sigma=sigma, sensitivity=S,
                               covariance=(S * sigma**2) @ S.T)
