"""The route of the plain command: which motion, weights and preload treatment a record gets.

``pilotdyn identify EXP.h5 --law LAW -o RESULT.json`` with no other option takes the route
the record calls for, from what the file says (:func:`choose_route`):

* **a simulated file with its noise record** (attribute ``noise``, written by
  ``simulate``: the level ε and the noisy channels):

  - ε = 0: kinematic reconstruction (ID+KIN) with the default weights, free preload
    (method ``power-balance``): exact on exact channels, nothing assumed;
  - ε > 0: ID+KIN with the per-axis inverse-variance weights of the recorded level
    (:func:`pilotdyn.estimation.weights.noise_weights`) and, for the ``-bias`` laws, the
    preload restricted to the minimum-norm equilibrium subspace (method
    ``power-balance-equilibrium``: a free preload makes the regressor singular to about
    1e-9 and any noise turns that into stiffness errors of thousands of %);
  - and when the record says the gyroscopes are exact while the arm poses are noisy (the
    paper's Section 4.4): the rate integration too (ID+KIN+RI,
    :func:`pilotdyn.estimation.reconstruction.integrate_rates`), crossover a quarter of the
    excitation's lowest frequency (0.05 Hz for the presets' 0.2 Hz). With noisy gyroscopes
    it is left out: their integrated noise swamps the coordinates (docs/noise-study.md);

* **an imported record** (``pilotdyn import``): the gyro motion
  (:func:`pilotdyn.estimation.smoother.gyro_motion`: raw gyroscopes and collective through
  the mechanism, docs/measured.md), the equilibrium-subspace preload for the ``-bias`` laws;
* **another record without a noise record**: ID+KIN with one weight per group from the
  residuals of a first reconstruction (:func:`pilotdyn.estimation.weights.residual_weights`;
  with ``--motion kinematic`` on an imported record, its positions, which come from doubly
  integrated accelerometers, keep their near-zero weight), the equilibrium-subspace preload
  for the ``-bias`` laws, no rate integration (nothing says the gyroscopes are the better
  channel).

The equilibrium-subspace preload is the simulator's convention (the minimum-norm preload that
holds the initial posture), not a physiological fact: a pilot's co-contraction adds preloads
that do no work at the posture and that this treatment sets to zero. The route's text says so
whenever it is used. Every choice can be forced by an option (``--motion``, ``--method``,
``--noise-weights``, ``--rate-integration``, ``--accelerations``, ``--w-*``); the route records
which were given.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..errors import PilotdynError

__all__ = ["Route", "choose_route", "route_motion", "RATE_CROSSOVER_HZ", "EQUILIBRIUM_CAVEAT",
           "IMPORTED_POSITION_WEIGHT"]

#: Hz, rate-integration crossover when the excitation band is not known: below the presets'
#: 0.2 Hz lowest excitation frequency (docs/noise-study.md, "Rate integration").
RATE_CROSSOVER_HZ = 0.05
#: what the equilibrium-subspace preload assumes, printed with every route that uses it
EQUILIBRIUM_CAVEAT = ("preload restricted to the minimum-norm equilibrium subspace (the simulator's "
                      "convention; a pilot's co-contraction preload, which does no work at the posture, "
                      "is set to zero: --method power-balance frees all six)")
#: 1/m^2, K_c of the positions of an imported record: they come from doubly integrated
#: accelerometers (docs/import.md), so orientations, collective and closure set the motion
IMPORTED_POSITION_WEIGHT = 1e-6
_GYROSCOPES = ("imu/upper_arm/angular_velocity", "imu/forearm/angular_velocity")
_POSES = tuple(f"imu/{s}/{c}" for s in ("upper_arm", "forearm") for c in ("position", "orientation"))


@dataclass(frozen=True)
class Route:
    """How a record is identified.

    Attributes
    ----------
    motion : {'kinematic', 'gyro', 'direct', 'truth'}
        Source of the joint motion.
    weights : str
        ``K_c`` of the kinematic route: ``default``, ``noise-record`` (the level the file
        records), ``level`` (``--noise-weights LEVEL``), ``residuals`` (measured files) or
        ``none`` for the other motions.
    epsilon : float or None
        The noise level the weights use (``noise-record``, ``level``).
    rate_crossover_hz : float or None
        Hz, crossover of the rate integration; None when not used.
    method : str
        Estimator (:data:`pilotdyn.estimation.identification.METHODS`).
    reasons : tuple of str
        Why each choice was made, in words.
    forced : tuple of str
        The options that were given explicitly.
    accelerations : {'gyroscopes', 'accelerometers'}
        Of the gyro motion: the derivative of the smoothed rates (default), or the arm
        sensors' accelerometers through the mechanism
        (:func:`pilotdyn.estimation.smoother.accelerometer_accelerations`; with the in-record
        mounting fit when the import estimated the mounting; worth it only with a mounting
        known to about 0.25 mm and 0.1 degree, docs/measured.md).
    """

    motion: str
    weights: str
    epsilon: float | None
    rate_crossover_hz: float | None
    method: str
    reasons: tuple = field(default_factory=tuple)
    forced: tuple = field(default_factory=tuple)
    accelerations: str = "gyroscopes"

    @property
    def label(self) -> str:
        """The noisy study's name of the route: ``ID+KIN``, ``ID+KIN+RI``, ``ID`` or ``truth``."""
        if self.motion == "kinematic":
            return "ID+KIN+RI" if self.rate_crossover_hz is not None else "ID+KIN"
        return {"direct": "ID", "truth": "truth", "gyro": "ID+GYRO"}.get(self.motion, self.motion)

    def text(self) -> str:
        """One paragraph for the screen: the route and why."""
        head = f"route {self.label}: motion {self.motion}"
        if self.motion == "kinematic":
            head += f", weights {self.weights}" + (f" (epsilon {self.epsilon:g})" if self.epsilon else "")
            if self.rate_crossover_hz is not None:
                head += f", rate integration above {self.rate_crossover_hz:g} Hz"
        if self.motion == "gyro":
            head += f", accelerations from the {self.accelerations}"
        head += f", method {self.method}"
        if self.forced:
            head += " [given: " + ", ".join(self.forced) + "]"
        return "\n".join([head] + [f"  - {r}" for r in self.reasons])

    def to_dict(self) -> dict:
        """Plain types, for RESULT.json's ``route``."""
        return {"label": self.label, "motion": self.motion, "weights": self.weights,
                "epsilon": self.epsilon, "rate_crossover_hz": self.rate_crossover_hz,
                "method": self.method, "accelerations": self.accelerations if self.motion == "gyro" else None,
                "reasons": list(self.reasons), "forced": list(self.forced)}


def choose_route(experiment, law: str | None = None, excitation_band=None, motion: str | None = None,
                 method: str | None = None, noise_weights=None, rate_crossover_hz=None,
                 accelerations: str | None = None) -> Route:
    """The route for a record: what its file says, overridden by the options given.

    Parameters
    ----------
    experiment : Experiment
        Its ``noise`` record (``{}`` for a measured file) and ``source`` (``xsens`` for an
        import); the truth is never looked at.
    law : str, optional
        The law to identify; the preload treatment matters for the ``-bias`` kinds only.
    excitation_band : (float, float), optional
        Hz, the seat excitation's band (simulated files: their scenario); the rate
        integration's crossover is a quarter of its lower edge, else :data:`RATE_CROSSOVER_HZ`.
    motion : {'kinematic', 'gyro', 'direct', 'truth'}, optional
        ``--motion``; default the kinematic reconstruction (``gyro`` for an imported record).
    method : str, optional
        ``--method``; default chosen from the noise record.
    noise_weights : str or float, optional
        ``--noise-weights``: a level, ``file``, or None to choose.
    rate_crossover_hz : float, optional
        ``--rate-integration``: Hz, or 0 for none; None to choose.
    accelerations : {'gyroscopes', 'accelerometers'}, optional
        ``--accelerations``, for the gyro motion only; default ``gyroscopes``.

    Returns
    -------
    Route

    Raises
    ------
    PilotdynError
        If ``--noise-weights file`` is asked of a file that records no noise, or
        ``--accelerations`` of another motion than ``gyro``.
    """
    from ..simulation.noise import resolve_noise_level

    record = experiment.noise if isinstance(experiment.noise, dict) else {}
    simulated = bool(record) and experiment.source != "xsens"
    eps = float(record.get("epsilon", 0.0) or 0.0) if simulated else None
    bias = law is not None and law.endswith("-bias")
    forced, reasons = [], []
    imported = experiment.source == "xsens"
    motion_ = motion or ("gyro" if imported else "kinematic")
    if motion is not None:
        forced.append(f"--motion {motion}")
    elif imported:
        reasons.append("gyro motion (raw gyroscopes and collective through the mechanism's kinematics): an "
                       "imported record's fused orientations are worse than its gyroscopes (docs/measured.md)")
    elif simulated:
        reasons.append("kinematic reconstruction of every channel (ID+KIN): on the paper's cases it "
                       "beats the direct motion (docs/noise-study.md)")
    else:
        reasons.append("kinematic reconstruction of every channel (ID+KIN)")
    noisy = set(record.get("channels") or ()) if simulated else set()

    # weights
    weights, level = "none", None
    if motion_ == "kinematic":
        if noise_weights is not None:
            forced.append(f"--noise-weights {noise_weights}")
            if noise_weights == "file":
                if not eps:
                    raise PilotdynError("--noise-weights file: the file records no measurement noise "
                                        "(attribute 'noise'); give a level")
                weights, level = "noise-record", eps
            else:
                weights, level = "level", resolve_noise_level(noise_weights)
        elif simulated and eps:
            weights, level = "noise-record", eps
            reasons.append(f"weights K_c: per-axis inverse variances of the noise the file records "
                           f"(epsilon {eps:g} on {len(noisy) or 'every'} channels)")
        elif simulated:
            weights = "default"
            reasons.append("weights K_c: the defaults (the file records no measurement noise)")
        else:
            weights = "residuals"
            reasons.append("weights K_c: one per group from the residuals of a first reconstruction "
                           "(a measured file records no noise level)"
                           + ("; imported positions (doubly integrated accelerometers) keep a "
                              "near-zero weight" if experiment.source == "xsens" else ""))

    # rate integration
    crossover = None
    if rate_crossover_hz is not None:
        if rate_crossover_hz:
            crossover = float(rate_crossover_hz)
            forced.append(f"--rate-integration {rate_crossover_hz:g}")
        else:
            forced.append("--rate-integration 0")
    elif motion_ == "kinematic" and simulated and eps:
        gyros_exact = not (set(_GYROSCOPES) & noisy)
        poses_noisy = bool(set(_POSES) & noisy)
        if gyros_exact and poses_noisy:
            low = float(excitation_band[0]) if excitation_band is not None else None
            crossover = low / 4.0 if low else RATE_CROSSOVER_HZ
            reasons.append(f"rate integration above {crossover:g} Hz (ID+KIN+RI): the file records exact "
                           f"gyroscopes and noisy arm poses, so the integrated rates give the coordinates "
                           f"above the crossover" + (f" (a quarter of the {low:g} Hz lowest excitation "
                                                     f"frequency)" if low else ""))
        else:
            reasons.append("no rate integration: the file records noisy gyroscopes, whose integrated "
                           "noise would swamp the coordinates")

    # estimator and preload
    if method is not None:
        forced.append(f"--method {method}")
        method_ = method
        if method == "power-balance-equilibrium" and bias:
            reasons.append(EQUILIBRIUM_CAVEAT)
    elif not bias:
        method_ = "power-balance"
    elif simulated and not eps:
        method_ = "power-balance"
        reasons.append("free preload, one per coordinate (the paper's CL2): exact on a noise-free record")
    else:
        method_ = "power-balance-equilibrium"
        reasons.append(EQUILIBRIUM_CAVEAT + ("; on a measured record this is an assumption to check"
                                             if not simulated else
                                             "; with a free preload any noise gives stiffness errors of "
                                             "thousands of %"))
    # accelerations of the gyro motion
    acc = "gyroscopes"
    if accelerations is not None:
        from .smoother import ACCELERATIONS, mounting_estimated

        if accelerations not in ACCELERATIONS:
            raise PilotdynError(f"--accelerations must be one of {', '.join(ACCELERATIONS)}, got {accelerations!r}")
        if motion_ != "gyro":
            raise PilotdynError(f"--accelerations sets the gyro motion's accelerations; the route's motion is "
                                f"{motion_} (give --motion gyro)")
        acc = accelerations
        forced.append(f"--accelerations {accelerations}")
        if accelerations == "accelerometers":
            fitted = mounting_estimated(experiment)
            reasons.append("accelerations from the arm sensors' accelerometers through the mechanism"
                           + (", after an in-record fit of each sensor's mounting (the import estimated it)"
                              if fitted else ", with the file's mounting as it is")
                           + ": better than the differentiated gyroscopes only with a mounting known to about "
                             "0.25 mm and 0.1 deg (docs/measured.md)")
    return Route(motion=motion_, weights=weights, epsilon=level, rate_crossover_hz=crossover, method=method_,
                 reasons=tuple(reasons), forced=tuple(forced), accelerations=acc)


def route_motion(mechanism, experiment, route: Route, gravity, overrides: dict | None = None,
                 progress=None):
    """The joint motion of a record along a route.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective (from the file's scenario).
    experiment : Experiment
        The record.
    route : Route
        From :func:`choose_route`.
    gravity : ndarray of shape (3,)
        m/s^2, world frame, as the file declares it.
    overrides : dict, optional
        ``K_c`` groups given explicitly (``position``, ``orientation``, ``collective``;
        ``--w-*``), applied over any weights the route chooses.
    progress : bool, optional
        Progress bar of the reconstruction (default: on a terminal).

    Returns
    -------
    Motion
        ``source`` ``kinematic`` (``kinematic+rates`` with the rate integration), ``direct``
        or ``truth``.
    """
    from dataclasses import replace

    from .direct import direct_motion
    from .reconstruction import ReconstructionWeights, integrate_rates, motion_from_truth, reconstruct
    from .weights import noise_weights, residual_weights

    if route.motion == "truth":
        return motion_from_truth(experiment)
    if route.motion == "direct":
        return direct_motion(mechanism, experiment)
    if route.motion == "gyro":
        from .smoother import gyro_motion

        return gyro_motion(mechanism, experiment, accelerations=route.accelerations, gravity=gravity)
    overrides = dict(overrides or {})
    if experiment.source == "xsens":
        overrides.setdefault("position", IMPORTED_POSITION_WEIGHT)
    if route.weights == "residuals":
        _, motion = residual_weights(mechanism, experiment, gravity,
                                     first=ReconstructionWeights(**overrides), keep=tuple(overrides))
    else:
        if route.weights in ("noise-record", "level") and route.epsilon:
            weights = replace(noise_weights(experiment, route.epsilon), **overrides)
        else:
            weights = ReconstructionWeights(**overrides)
        motion = reconstruct(mechanism, experiment, weights, gravity=gravity, progress=progress)
    if route.rate_crossover_hz is not None:
        motion = integrate_rates(mechanism, motion, route.rate_crossover_hz)
    return motion
