"""The virtual vibration test (paper Section 4.1; ``docs/experiment-file.md``).

Forward dynamics of the arm on the collective, the seat shaken by a prescribed translation.
The mechanism is described in the seat frame, which translates without rotating, so the
seat's acceleration enters exactly as a fictitious gravity ``g - a_seat(t)`` (Pinocchio's
``model.gravity``). The dynamics are the closed chain's KKT system of Pinocchio's
``constraintDynamics``; the integrator is the classical fixed-step Runge-Kutta 4 with the seat
motion evaluated exactly at every stage. The whole loop runs compiled
(:mod:`pilotdyn.model.compiled`, numba) for a linear law on a mechanism of revolute joints with
one 6D weld (pilotdyn's own and the .osim arms); otherwise each evaluation is one call of
Pinocchio's ``constraintDynamics`` from Python (a nonlinear law's torque is Python). After each
output sample the state is projected back on the closure manifold (one Gauss-Newton step on
the 6 closure equations, then the velocity made tangent: :meth:`Mechanism.restore_step`), so
the stored motion satisfies the closure, at position and velocity level, to round-off; the
closure violation of the stored samples is then computed for all of them at once.

With gravity, the imposed law carries the preload ``m0`` that holds the initial configuration
in static equilibrium (:func:`equilibrium_preload`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..checks import check_gravity
from ..errors import SimulationError
from ..model.dynamics import Dynamics, imposed_law
from ..model.laws import JointLaw
from ..model.linearization import linearize
from ..model.mechanism import Mechanism
from ..model.sensors import add_imu_frames, imu_channels
from ..progress import progress_bar
from .excitation import SeatExcitation, seat_motion

__all__ = ["Truth", "Experiment", "simulate", "stable_substeps", "measured_seat_motion",
           "measured_channels"]


@dataclass(frozen=True)
class Truth:
    """What only a simulation knows.

    Attributes
    ----------
    q, v, a : ndarray of shape (n, 8)
        Coordinates (rad), rates (rad/s), accelerations (rad/s^2), order of
        :data:`pilotdyn.model.mechanism.COORDINATES`, relative to the seat.
    seat_velocity : ndarray of shape (n, 3)
        m/s, world.
    law : JointLaw
        The imposed law (with its equilibrium preload when gravity is on).
    gravity : ndarray of shape (3,)
        m/s^2, world.
    closure_violation : (float, float)
        Largest closure violation over the stored samples: translation (m), rotation (rad).
    model_error : dict or None
        When the scenario had a ``[model_error]``: the factors applied and the nominal and
        true segments (:meth:`pilotdyn.model.model_error.ModelError.record`).
    """

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    seat_velocity: np.ndarray
    law: JointLaw
    gravity: np.ndarray
    closure_violation: tuple
    model_error: dict | None = None


@dataclass(frozen=True)
class Experiment:
    """An experiment record: the measured channels (``docs/experiment-file.md``) and, if simulated, the truth.

    Attributes
    ----------
    time : ndarray of shape (n,)
        s, uniform.
    seat_position, seat_acceleration : ndarray of shape (n, 3)
        m and m/s^2 of the seat reference point, world.
    collective_angle : ndarray of shape (n,)
        rad, about the hinge, positive up.
    imus : dict of str to ImuChannels
    mounts : tuple of ImuMount
    source : str
        ``simulated``, ``xsens``, ...
    scenario : str
        Full text of the scenario that produced it.
    truth : Truth or None
    noise : dict
        Description of the noise applied to the channels (empty when none).
    gravity : ndarray of shape (3,) or None
        m/s^2, world: the gravity the record was made under, when known (a simulation's, or
        an experiment file's ``gravity`` attribute); None when the file does not say.
    notes : tuple of str
        What the reader of a file wants the user told (an interchange file, an ignored
        group), one sentence each; the command line prints them.
    alignment : dict
        What an import estimated about the sensors' alignment, with one standard deviation
        each (``pilotdyn import``; empty otherwise): ``mounting_deg`` {sensor: deg, per axis
        of the mounting rotation}, ``clock_offset_s`` (s), ``gyro_bias`` {sensor: rad/s per
        axis}; and ``noise_at_rest`` {``gyro``: {sensor: rad/s per axis}, ``collective``: rad},
        the standard deviations at rest. ``pilotdyn identify`` propagates them into the standard errors
        (:mod:`pilotdyn.estimation.uncertainty`).
    """

    time: np.ndarray
    seat_position: np.ndarray
    seat_acceleration: np.ndarray
    collective_angle: np.ndarray
    imus: dict
    mounts: tuple
    source: str = "simulated"
    scenario: str = ""
    truth: Truth | None = None
    noise: dict = field(default_factory=dict)
    gravity: np.ndarray | None = None
    notes: tuple = ()
    alignment: dict = field(default_factory=dict)

    @property
    def sample_rate(self) -> float:
        """Hz."""
        return 1.0 / float(self.time[1] - self.time[0])


def stable_substeps(mechanism: Mechanism, law: JointLaw, gravity: np.ndarray, sample_rate: float,
                    limit: float = 2.0, max_step: float = 5e-3) -> int:
    """Fewest RK4 steps per output sample with ``h |s_max| <= limit`` and ``h <= max_step``.

    ``max_step`` (s) keeps the excitation's harmonics resolved: at 5 ms the coordinates of
    the table6 preset agree with a 4x finer integration to 1.2e-4 of their largest value
    (``tests/test_simulation_experiment.py::test_default_step_is_accurate``). The stored channels are functions of the stored state, so they are mutually
    consistent whatever the step; the step only sets how close the run is to the exact
    solution of the equations of motion.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective.
    law : JointLaw
        The imposed law (its stiffness and damping set the fastest eigenvalue).
    gravity : ndarray of shape (3,)
        m/s^2, world frame (it adds the preload's geometric stiffness).
    sample_rate : float
        Output samples per second, Hz.
    limit : float
        Largest ``h |s|`` allowed for the fastest eigenvalue ``s`` of the linearised system.
    max_step : float
        Largest RK4 step, s.

    Returns
    -------
    int
        RK4 steps per output sample.
    """
    fastest = np.max(np.abs(np.linalg.eigvals(linearize(mechanism, law, gravity).A)))
    return max(1, int(np.ceil(fastest / (limit * sample_rate))),
               int(np.ceil(1.0 / (max_step * sample_rate) - 1e-9)))


def simulate(mechanism: Mechanism, law: JointLaw, excitation, mounts,
             duration: float = 30.0, sample_rate: float = 200.0, substeps: int | None = None,
             gravity: np.ndarray = (0.0, 0.0, 0.0), projection_tolerance: float = 1e-14,
             progress: bool | None = None, scenario_text: str = "",
             preload: str = "equilibrium", engine: str = "auto") -> Experiment:
    """Run the virtual experiment.

    Parameters
    ----------
    mechanism : Mechanism
    law : JointLaw
        Imposed law; with gravity and ``preload='equilibrium'`` it is given the equilibrium
        preload (kind ``*-bias``).
    excitation : SeatExcitation or callable
        The seat motion: a :class:`SeatExcitation` (the shaker's random signal), or a
        function ``(duration, step) -> SeatMotion`` giving it on a uniform grid (a measured
        seat motion, see :func:`measured_seat_motion`).
    mounts : sequence of ImuMount
    duration : float
        s.
    sample_rate : float
        Hz, output rate of the channels.
    substeps : int, optional
        Runge-Kutta steps per output sample; fewer than stability needs is an error. Default: the fewest that keep ``h |s_max|`` at
        most 2 (RK4's real-axis stability limit is 2.785), ``s_max`` being the fastest pole
        of the mechanism linearised about its initial configuration (the hand turning on
        the handle against the wrist is a fast, heavily damped mode).
    gravity : ndarray of shape (3,)
        m/s^2, world frame: ``(0, 0, -9.80665)`` or zero (:func:`pilotdyn.model.dynamics.gravity_vector`).
    projection_tolerance : float
        m and rad; tolerance of the full Gauss-Newton projection used when a sample drifted
        off the closure by more than 1e-9 (:meth:`Mechanism.restore_step`; the 5 ms steps
        drift by about 1e-10). The state is projected at every sample (position and
        velocity): when the projection ran only past a tolerance of 1e-11, the velocity
        drifted off the tangent space by about 1e-10, the constraint reaction then did work
        (about 1e-9 of the joint power) and the identification of weakly excited parameters
        suffered from it (Table 9 shoulder damping y: 5.3 % error at 1e-11, 0.014 % at 1e-14).
    progress : bool, optional
        Show a progress bar (default: when standard error is a terminal).
    scenario_text : str
        Stored in the experiment.
    preload : {'equilibrium', 'law'}
        With gravity, give the law the preload that holds the initial configuration
        (the virtual experiment), or keep the law's own ``m0`` (a re-simulation with an
        identified law).
    engine : {'auto', 'compiled', 'pinocchio'}
        What evaluates the dynamics and runs the loop: ``compiled``, the numba kernels of
        :mod:`pilotdyn.model.compiled` (about 5 times faster, ``docs/performance.md``; the
        coordinates agree with Pinocchio's path to round-off); ``pinocchio``, one
        ``constraintDynamics`` call per evaluation from Python. ``auto`` takes ``compiled``
        when the mechanism is supported (:func:`pilotdyn.model.compiled.unsupported_reason`)
        and the law is linear, ``pinocchio`` otherwise.

    Returns
    -------
    Experiment
        With its ``truth``.

    Raises
    ------
    SimulationError
        If the integration diverges or the closure cannot be restored, or ``engine`` is
        ``compiled`` for a mechanism or law it does not run.
    """
    n_samples = int(round(duration * sample_rate))
    g = check_gravity(gravity)
    if substeps is None:
        substeps = stable_substeps(mechanism, law, g, sample_rate)
    else:
        needed = stable_substeps(mechanism, law, g, sample_rate, max_step=np.inf)
        if substeps < needed:
            raise SimulationError(
                f"substeps = {substeps} makes RK4 unstable with this law at {sample_rate:g} Hz "
                f"(the fastest pole needs at least {needed}); omit substeps to choose it automatically")
    h = 1.0 / (sample_rate * substeps)
    if preload not in ("equilibrium", "law"):
        raise SimulationError(f"preload must be 'equilibrium' or 'law', got {preload!r}")
    if preload == "equilibrium":
        law = imposed_law(mechanism, law, g)
    # the seat motion on the half-step grid of RK4 (its mid-step stages)
    if isinstance(excitation, SeatExcitation):
        seat = seat_motion(excitation, n_samples / sample_rate, h / 2)
    else:
        seat = excitation(n_samples / sample_rate, h / 2)
    if _engine(mechanism, law, engine) == "compiled":
        from ..model.compiled import compiled_model, integrate

        with progress_bar(duration, progress) as bar:
            # the closure violation of the stored samples comes with it (the restore's residual)
            QVA, worst = integrate(compiled_model(mechanism), law, mechanism.q0(),
                                   np.subtract(g, seat.acceleration), n_samples, substeps, h,
                                   sample_rate, projection_tolerance, bar=bar)
    else:
        dyn = Dynamics(mechanism, law, g)
        with progress_bar(duration, progress) as bar:
            QVA = _integrate(mechanism, dyn, seat.acceleration, n_samples, substeps, h, sample_rate,
                             projection_tolerance, bar)
        worst = None
    nq = mechanism.nq
    Q, V, A = (np.ascontiguousarray(QVA[:, i * nq:(i + 1) * nq]) for i in range(3))
    if worst is None:
        worst = _closure_violation(mechanism, Q)
    if max(worst) > 1e-9:
        raise SimulationError(f"closure violated by {max(worst):.2e} along the run")
    idx = np.arange(n_samples + 1) * substeps * 2
    seat_pos = seat.position[idx]
    seat_acc = seat.acceleration[idx]
    frame_ids = add_imu_frames(mechanism, mounts)
    imus = imu_channels(mechanism, frame_ids, Q, V, A, seat_pos, seat_acc, g)
    truth = Truth(q=Q, v=V, a=A, seat_velocity=seat.velocity[idx], law=law, gravity=g,
                  closure_violation=(float(worst[0]), float(worst[1])))
    return Experiment(time=seat.time[idx], seat_position=seat_pos, seat_acceleration=seat_acc,
                      collective_angle=Q[:, 7].copy(), imus=imus, mounts=tuple(mounts),
                      source="simulated", scenario=scenario_text, truth=truth, gravity=g.copy())



def _engine(mechanism: Mechanism, law: JointLaw, engine: str) -> str:
    """``compiled`` or ``pinocchio``: what runs :func:`simulate`'s loop (its ``engine`` argument)."""
    if engine == "pinocchio":  # needs neither numba nor the kernels' module
        return engine
    from ..model.compiled import choose_engine

    return choose_engine(mechanism, engine, "pinocchio", SimulationError, "run this simulation",
                         None if law.is_linear else f"the law {law.kind} is not linear")


def _closure_violation(mechanism: Mechanism, Q: np.ndarray) -> tuple:
    """Largest closure violation of the stored samples ``Q`` (n, nq): translation (m), rotation
    (rad), of the residual ``-log6`` of :meth:`Mechanism.closure_residual`, all samples at once."""
    from ..model.kinematics import closure_residuals

    phi = closure_residuals(mechanism, Q)
    return (float(np.sqrt(np.max(np.einsum("ni,ni->n", phi[:, :3], phi[:, :3])))),
            float(np.sqrt(np.max(np.einsum("ni,ni->n", phi[:, 3:], phi[:, 3:])))))


def _integrate(mechanism: Mechanism, dyn: Dynamics, seat_acc_grid: np.ndarray, n_samples: int,
               substeps: int, h: float, sample_rate: float, projection_tolerance: float, bar):
    """Classical RK4 from the initial configuration at rest, the closure restored at every output
    sample (:meth:`Mechanism.restore_step`): ``[q, v, a]`` of the ``n_samples + 1`` samples (shape
    (n + 1, 3 nq)). ``seat_acc_grid`` (m/s^2, world) is on
    the half-step grid. The hot path of :func:`simulate`: everything it uses is bound locally."""
    evaluate = dyn.stacked()
    data = mechanism.model.createData()
    cdata = mechanism.constraint.createData()
    nq = mechanism.nq
    QVA = np.empty((n_samples + 1, 3 * nq))  # [q, v, a] per sample, stored in one copy
    # Runge-Kutta stages s = 1..4 in one buffer, row s = [q_s, v_s, a_s]: x_s = [q_s, v_s] is
    # the stage's state and d_s = [v_s, a_s] its derivative, both contiguous views, so each
    # stage update is two in-place calls on 16 numbers; row 0 holds (q, v) at the step start.
    W = np.zeros((4, 3 * nq))
    x = [W[s, :2 * nq] for s in range(4)]
    qs = [W[s, :nq] for s in range(4)]
    vs = [W[s, nq:2 * nq] for s in range(4)]
    d = [W[s, nq:] for s in range(4)]
    acc = [W[s, 2 * nq:] for s in range(4)]
    x1, x2, x3, x4 = x
    q1, q2, q3, q4 = qs
    v1, v2, v3, v4 = vs
    d1, d2, d3, d4 = d
    a1, a2, a3, a4 = acc
    tmp = np.empty(2 * nq)
    incr = np.empty(2 * nq)
    multiply, add = np.multiply, np.add
    q1[:] = mechanism.q0()
    v1[:] = 0.0
    # the RK4 coefficients as vectors: an array-array ufunc call is about half the cost of an
    # array-scalar one on 16 numbers, and c * x is the same number either way
    c_half, c_full, c_two, c_sixth = (np.full(2 * nq, c) for c in (0.5 * h, h, 2.0, h / 6.0))
    # total gravity g - a_seat on the whole grid at once (the same numbers as row by row), as a
    # list of row views: list indexing is cheaper than array indexing
    gravity_rows = list(np.subtract(dyn.g, seat_acc_grid))
    restore_step = mechanism.restore_step
    quick_q_sq = 100.0 * (1.0 - 1e-12)
    isfinite = math.isfinite
    update_every = max(1, n_samples // 200)
    for k in range(n_samples + 1):
        # output sample k: restore the closure if needed, store, check
        i2 = 2 * k * substeps
        # restore the closure at every sample: one Gauss-Newton step on the positions and the
        # velocity made tangent (its drift is what makes the reactions work), in place
        restore_step(q1, v1, data, cdata, projection_tolerance)
        evaluate(x1, q1, v1, a1, gravity_rows[i2])
        QVA[k] = W[0]
        # diverged: a non-finite acceleration or |q_i| > 10 rad; a finite a.a and a small
        # q.q exclude both, the element-wise test runs only otherwise
        if not (isfinite(a1.dot(a1)) and q1.dot(q1) < quick_q_sq) and (
                not np.all(np.isfinite(a1)) or np.abs(q1).max() > 10.0):
            raise SimulationError(f"simulation diverged at t = {k / sample_rate:.3f} s")
        if k % update_every == 0:
            bar.n = k / sample_rate
            bar.refresh()
        if k == n_samples:
            break
        for j in range(substeps):
            if j:
                i2 += 2
                evaluate(x1, q1, v1, a1, gravity_rows[i2])
            # classical Runge-Kutta 4 on (q, v); all joints are revolute, so q + dq is exact
            ah = gravity_rows[i2 + 1]
            multiply(d1, c_half, tmp)
            add(x1, tmp, x2)
            evaluate(x2, q2, v2, a2, ah)
            multiply(d2, c_half, tmp)
            add(x1, tmp, x3)
            evaluate(x3, q3, v3, a3, ah)
            multiply(d3, c_full, tmp)
            add(x1, tmp, x4)
            evaluate(x4, q4, v4, a4, gravity_rows[i2 + 2])
            # x += (h/6) (d1 + 2 d2 + 2 d3 + d4), summed in that order
            multiply(d2, c_two, incr)
            add(d1, incr, incr)
            multiply(d3, c_two, tmp)
            add(incr, tmp, incr)
            add(incr, d4, incr)
            multiply(incr, c_sixth, incr)
            add(x1, incr, x1)
    return QVA


def measured_seat_motion(experiment: Experiment):
    """The experiment's measured seat motion as a source for :func:`simulate`.

    Seat position and acceleration are interpolated by cubic splines through the samples
    (velocity: derivative of the position spline), so a re-simulation is driven by what was
    measured, on whatever grid its integrator needs.

    Returns
    -------
    callable
        ``(duration, step) -> SeatMotion`` on ``t0, t0 + step, ...``, times relative to the
        record's start.
    """
    from scipy.interpolate import CubicSpline

    from .excitation import SeatMotion

    t = experiment.time - experiment.time[0]
    pos = CubicSpline(t, experiment.seat_position - experiment.seat_position[0], axis=0)
    acc = CubicSpline(t, experiment.seat_acceleration, axis=0)

    def source(duration: float, step: float):
        n = int(round(duration / step))
        if duration > t[-1] * (1 + 1e-12):
            raise SimulationError(f"the measured seat motion lasts {t[-1]:.3f} s, {duration:.3f} s asked")
        grid = np.arange(n + 1) * step
        return SeatMotion(time=grid, position=pos(grid), velocity=pos(grid, 1), acceleration=acc(grid))

    return source


def measured_channels(experiment: Experiment) -> dict:
    """The measured channels by their file names (``docs/experiment-file.md``).

    Parameters
    ----------
    experiment : Experiment
        A simulated or imported experiment.

    Returns
    -------
    dict of str to ndarray
        ``seat/position`` (n, 3) m, ``seat/acceleration`` (n, 3) m/s^2, ``collective/angle``
        (n,) rad, and per IMU ``imu/NAME/position`` (n, 3) m, ``.../orientation`` (n, 4)
        quaternion (w, x, y, z), ``.../specific_force`` (n, 3) m/s^2 and
        ``.../angular_velocity`` (n, 3) rad/s, in the sensor frame where the file says so.
    """
    channels = {"seat/position": experiment.seat_position,
                "seat/acceleration": experiment.seat_acceleration,
                "collective/angle": experiment.collective_angle}
    for name, ch in experiment.imus.items():
        for field_name in ("position", "orientation", "specific_force", "angular_velocity"):
            channels[f"imu/{name}/{field_name}"] = getattr(ch, field_name)
    return channels


#: Named sets of noisy channels: every measured channel (``docs/noise.md``), or the arm
#: sensors' positions and orientations only, as the paper's Section 4.4 ("two signals are
#: added to the arm and forearm position and orientation measurements").
