"""The arm's impedance in the mechanism's own independent coordinates (issue 15, item 2).

The arm holding the collective has 2 degrees of freedom. Its independent coordinates are

    z = (collective, grip)

the collective's rotation about its hinge and the hand's rotation about the handle axis (both
rad, zero in the reference posture ``q0``); the six arm coordinates follow from the closure,
``q = q(z)``, with ``dq/dz = N_z(q)`` (shape (8, 2), rows ``collective`` and ``grip`` the
identity). Near ``q0`` the arm acts on ``z`` as

    Q_z = -c - K_z z - R_z ż           (the reduced generalised force, N m)

with ``K_z = d²V/dz²`` the Hessian of the total potential (the joint laws' elastic energy and
preload work, and gravity) along the closure at ``q0``: ``N_zᵀ K N_z`` plus the geometric
stiffness of the preload and of gravity, ``Σ_i (∂V/∂q_i) ∂²q_i/∂z²`` and ``N_zᵀ H_g N_z``; and
``R_z = N_zᵀ R N_z``. One record determines ``K_z`` and ``R_z`` (3 + 3 numbers) even when it
cannot determine the 6 + 6 joint values (docs/identifiability.md).

Estimator (``reduced-equations``): the equations of motion projected on the closure's
tangent space, two equations per sample,

    N_z(q)ᵀ RNEA(q, q̇, q̈; gravity = -a_seat) = N_z(q)ᵀ (τ_law - ∂V_g/∂q) = -∂V/∂z - R_z ż

(the closure's reaction drops out, ``J N_z = 0``, and ``N_zᵀ ∂V/∂q = ∂V/∂z`` along the
manifold), fitted by least squares for the symmetric ``K_z``, ``R_z`` and the static term
``c`` (which the equilibrium makes zero; it is left free, so no preload convention enters).
Gravity and the preload are never modelled: their geometric stiffness is measured. The two
equations are weighted by the inverse of their residual variance (two passes). Standard
errors: the larger of the least-squares one and a delete-one-block jackknife over 10 blocks,
as for the per-joint law.

On a motion whose accelerations are differentiated sensor signals (the gyroscope motion, which
carries its band, ``Motion.band_hz``) the equations are band-limited to it and, by default,
weighted per frequency by each equation's modelled noise with the coupling read from the
collective equation (``reduced-equations-iv-noise-weighted``, :func:`_identify_impedance_weighted`),
or from both equations when the gyroscopes are good enough to carry the collective coordinate
(``Motion.collective_share`` below :data:`COLLECTIVE_SHARE_MIN`, :func:`default_coupling`;
docs/identification.md, docs/measured.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..errors import PilotdynError
from ..model.laws import JointLaw
from ..model.dynamics import gravity_workspace
from ..model.mechanism import COLLECTIVE, GRIP, N_LAW, Mechanism
from ..progress import progress_bar

__all__ = ["Impedance", "REDUCED_COORDINATES", "tangent_map", "reduced_configuration",
           "impedance_of_law", "identify_impedance", "seat_acceleration_from_position", "collective_impedance",
           "reduced_forces", "seat_input", "format_impedance", "default_weighting", "default_coupling", "COLLECTIVE_SHARE_MIN"]

#: The independent coordinates z, in this order (names of :data:`pilotdyn.model.mechanism.COORDINATES`).
REDUCED_COORDINATES = ("collective", "grip")
_IND = np.array([COLLECTIVE, GRIP])
_DEP = np.arange(N_LAW)
# symmetric 2x2 from its 3 entries (11, 12, 22)
_SYM = ((0, 0), (0, 1), (1, 1))
# unknowns of the reduced equations (see _design)
NU = 18


def _sym(v) -> np.ndarray:
    return np.array([[v[0], v[1]], [v[1], v[2]]])


def tangent_map(mechanism: Mechanism, q: np.ndarray, data=None, cdata=None) -> np.ndarray:
    """``N_z(q) = dq/dz`` on the closure, shape (8, 2).

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective.
    q : ndarray of shape (8,)
        rad, a configuration on the closure.
    data, cdata : optional
        Pinocchio workspaces (``model.createData()``, ``constraint.createData()``).

    Returns
    -------
    ndarray of shape (8, 2)
        Column j: the rates of the 8 coordinates (rad/s) for a unit rate of
        ``REDUCED_COORDINATES[j]``; rows ``collective`` and ``grip`` are the identity.

    Raises
    ------
    PilotdynError
        When the six arm coordinates cannot follow the hand (a singular arm pose).
    """
    J = mechanism.closure_jacobian(q, data, cdata)
    Jd = J[:, _DEP]
    if np.linalg.cond(Jd) > 1e10:
        raise PilotdynError("the arm is at a singular pose: its six joints cannot follow the hand")
    N = np.zeros((q.size, 2))
    N[_IND] = np.eye(2)
    N[_DEP] = -np.linalg.solve(Jd, J[:, _IND])
    return N


def reduced_configuration(mechanism: Mechanism, z: np.ndarray, data=None, cdata=None) -> np.ndarray:
    """The configuration on the closure with independent coordinates ``z``, shape (8,).

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective.
    z : ndarray of shape (2,)
        rad, ``(collective, grip)`` (:data:`REDUCED_COORDINATES`).
    data, cdata : optional
        Pinocchio workspaces.

    Returns
    -------
    ndarray of shape (8,)
        rad; the six arm coordinates solved by Newton from ``q0`` (closure residual < 1e-14).
    """
    if data is None:
        data = mechanism.model.createData()
        cdata = mechanism.constraint.createData()
    q = mechanism.q0()
    q[_IND] = z
    for _ in range(40):
        r = mechanism.closure_residual(q, data, cdata)
        if np.max(np.abs(r)) < 1e-14:
            return q
        J = mechanism.closure_jacobian(q, data, cdata)
        q[_DEP] -= np.linalg.solve(J[:, _DEP], r)
    raise PilotdynError("the closure cannot be solved for the arm at this collective and grip angle")


def _static_force(mechanism, law, gravity, q, data, cdata):
    """Reduced static force ``Q_z = N_zᵀ(τ_law(q, 0) - G(q))`` at ``q``, N m, shape (2,)."""
    model = mechanism.model
    with gravity_workspace(model):
        model.gravity.linear = gravity
        G = pin.computeGeneralizedGravity(model, data, q).copy()
    tau = -G
    tau[:N_LAW] -= law.moment(q[:N_LAW], np.zeros(N_LAW))
    return tangent_map(mechanism, q, data, cdata).T @ tau


def impedance_of_law(mechanism: Mechanism, law: JointLaw, gravity: np.ndarray,
                     step: float = 1e-5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reduced stiffness, damping and mass of the arm under a joint law, at ``q0``.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective.
    law : JointLaw
        The joint law, its preload included (the imposed law of a simulated experiment, or an
        identified ``-bias`` law).
    gravity : ndarray of shape (3,)
        m/s^2, world frame.
    step : float
        rad, central-difference step on ``z``.

    Returns
    -------
    stiffness : ndarray of shape (2, 2)
        ``K_z``, N m/rad: ``-dQ_z/dz`` by central differences of the reduced static force on
        the closure (elastic, preload and gravity stiffness), symmetrised.
    damping : ndarray of shape (2, 2)
        ``R_z = N_zᵀ R N_z``, N m s/rad.
    mass : ndarray of shape (2, 2)
        ``M_z = N_zᵀ M N_z``, kg m^2 (the arm's and the collective's inertia, from the body model).
    """
    data = mechanism.model.createData()
    cdata = mechanism.constraint.createData()
    K = np.zeros((2, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = step
        qp = reduced_configuration(mechanism, e, data, cdata)
        qm = reduced_configuration(mechanism, -e, data, cdata)
        K[:, j] = -(_static_force(mechanism, law, gravity, qp, data, cdata)
                    - _static_force(mechanism, law, gravity, qm, data, cdata)) / (2 * step)
    q0 = mechanism.q0()
    N = tangent_map(mechanism, q0, data, cdata)
    P = N[:N_LAW]
    R = P.T @ (law.damping[:, None] * P)
    M = N.T @ pin.crba(mechanism.model, data, q0) @ N
    return 0.5 * (K + K.T), R, 0.5 * (M + M.T)


def collective_impedance(K: np.ndarray, R: np.ndarray) -> tuple[float, float]:
    """Stiffness and damping seen at the collective, the hand free to turn on the handle.

    ``Z(s) = Z_cc - Z_cg Z_gg⁻¹ Z_gc`` with ``Z = K + s R`` (the grip condensed out), to first
    order in ``s``: ``k_c = K_cc - K_cg²/K_gg`` and
    ``r_c = R_cc - 2 R_cg K_cg/K_gg + K_cg² R_gg/K_gg²``.

    Parameters
    ----------
    K : ndarray of shape (2, 2)
        N m/rad, reduced stiffness on ``(collective, grip)``.
    R : ndarray of shape (2, 2)
        N m s/rad, reduced damping.

    Returns
    -------
    k_c : float
        N m/rad, quasi-static stiffness about the hinge.
    r_c : float
        N m s/rad, low-frequency damping about the hinge.
    """
    a = K[0, 1] / K[1, 1]
    return float(K[0, 0] - K[0, 1] * a), float(R[0, 0] - 2 * R[0, 1] * a + R[1, 1] * a * a)


def reduced_forces(mechanism: Mechanism, q: np.ndarray, v: np.ndarray, a: np.ndarray,
                   seat_acceleration: np.ndarray, progress=None) -> np.ndarray:
    """The equations of motion projected on the closure, ``N_z(q)ᵀ RNEA(q, q̇, q̈; -a_seat)``.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective (``model.gravity`` is used as workspace and restored).
    q, v, a : ndarray of shape (n, 8)
        Coordinates (rad), rates (rad/s) and accelerations (rad/s^2) relative to the seat.
    seat_acceleration : ndarray of shape (n, 3)
        m/s^2, world frame.
    progress : bool, optional
        Progress bar on standard error, in samples (default: when it is a terminal).

    Returns
    -------
    ndarray of shape (n, 2)
        N m on ``(collective, grip)``: the generalised force of the joint laws and gravity,
        ``-∂V/∂z - R_z ż`` on an exact motion.
    """
    model = mechanism.model
    data = model.createData()
    cdata = mechanism.constraint.createData()
    out = np.empty((q.shape[0], 2))
    with (progress_bar(float(q.shape[0]), progress, desc="impedance", unit="samples") as bar,
          gravity_workspace(model)):
        for i in range(q.shape[0]):
            model.gravity.linear = -seat_acceleration[i]
            tau = pin.rnea(model, data, q[i], v[i], a[i]).copy()
            out[i] = tangent_map(mechanism, q[i], data, cdata).T @ tau
            if (i + 1) % 1000 == 0:
                bar.update(1000)
    return out


@dataclass(frozen=True)
class Impedance:
    """The arm's impedance on ``z = (collective, grip)`` at the reference posture.

    Attributes
    ----------
    stiffness, damping : ndarray of shape (2, 2)
        ``K_z`` (N m/rad) and ``R_z`` (N m s/rad), symmetric.
    stiffness_stderr, damping_stderr : ndarray of shape (2, 2)
        Their standard errors.
    static : ndarray of shape (2,)
        N m, the fitted ``c`` (zero when ``q0`` is a static equilibrium).
    mass : ndarray of shape (2, 2)
        kg m^2, ``M_z`` from the body model (not identified).
    collective : dict
        ``stiffness`` and ``damping`` at the collective (:func:`collective_impedance`) with
        their ``*_stderr``.
    residual_rms : ndarray of shape (2,)
        N m, per equation.
    condition_number : float
        Of the column-scaled, weighted regressor.
    n_samples : int
    method : str
    covariance : ndarray of shape (6, 6), optional
        Of ``(K11, K12, K22, R11, R12, R22)``: the instrumental-variable correlation scaled to
        the reported standard errors (for combining records, :mod:`pilotdyn.estimation.records`).
    response : ndarray of shape (6, m), optional
        With ``extra`` regressors given to :func:`identify_impedance`: the change of
        ``(K11, K12, K22, R11, R12, R22)`` per unit coefficient of each extra column added to the
        projected forces, the final fit's weights and instruments held (the fit is linear in
        the forces then; :mod:`pilotdyn.estimation.inertia`).
    band_hz : float, optional
        Hz, the low-pass every term of the equations went through (None: the whole band).
    """

    stiffness: np.ndarray
    damping: np.ndarray
    stiffness_stderr: np.ndarray
    damping_stderr: np.ndarray
    static: np.ndarray
    mass: np.ndarray
    collective: dict
    residual_rms: np.ndarray
    condition_number: float
    n_samples: int
    method: str = "reduced-equations"
    covariance: np.ndarray | None = None
    response: np.ndarray | None = None
    band_hz: float | None = None

    def to_dict(self, mechanism: Mechanism | None = None, imposed: JointLaw | None = None,
                gravity: np.ndarray | None = None, law: JointLaw | None = None) -> dict:
        """The ``impedance`` entry of RESULT.json.

        Parameters
        ----------
        mechanism : Mechanism, optional
            Needed with ``imposed`` or ``law``.
        imposed : JointLaw, optional
            The imposed law (preload included): adds ``imposed`` matrices and ``error_percent``
            (entrywise, relative to the largest entry of the same matrix so a near-zero
            off-diagonal term is not divided by itself).
        gravity : ndarray of shape (3,), optional
            m/s^2, world frame, with ``imposed`` or ``law``.
        law : JointLaw, optional
            The per-joint law identified from the same record: adds ``from_law``, the impedance
            that law implies (for comparison).

        Returns
        -------
        dict
            JSON-ready, SI units.
        """
        out = {"coordinates": list(REDUCED_COORDINATES),
               "coordinates_meaning": ["collective rotation about its hinge, rad",
                                       "hand rotation about the handle axis (grip), rad"],
               "method": self.method, "posture": "reference (q = 0, the initial configuration)",
               "stiffness": self.stiffness.tolist(), "damping": self.damping.tolist(),
               "stiffness_stderr": self.stiffness_stderr.tolist(),
               "damping_stderr": self.damping_stderr.tolist(),
               "units": {"stiffness": "N m/rad", "damping": "N m s/rad", "mass": "kg m^2"},
               "mass": self.mass.tolist(), "static": self.static.tolist(),
               "collective": dict(self.collective),
               "residual_rms": self.residual_rms.tolist(),
               "condition_number": self.condition_number, "n_samples": self.n_samples,
               "band_hz": self.band_hz}
        if law is not None and mechanism is not None:
            Kl, Rl, _ = impedance_of_law(mechanism, law, gravity)
            out["from_law"] = {"stiffness": Kl.tolist(), "damping": Rl.tolist()}
        if imposed is not None and mechanism is not None:
            Ki, Ri, _ = impedance_of_law(mechanism, imposed, gravity)
            kc, rc = collective_impedance(Ki, Ri)
            out["imposed"] = {"stiffness": Ki.tolist(), "damping": Ri.tolist(),
                              "collective": {"stiffness": kc, "damping": rc}}
            out["error_percent"] = {
                "stiffness": _relative_error(self.stiffness, Ki).tolist(),
                "damping": _relative_error(self.damping, Ri).tolist(),
                "collective": {"stiffness": 100 * (self.collective["stiffness"] - kc) / kc,
                               "damping": 100 * (self.collective["damping"] - rc) / rc}}
            out["largest_error_percent"] = float(max(np.max(np.abs(out["error_percent"]["stiffness"])),
                                                     np.max(np.abs(out["error_percent"]["damping"]))))
        return out


def _relative_error(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """% error of each entry relative to the largest |entry| of ``ref`` (diagonal: its own)."""
    scale = np.full(ref.shape, np.max(np.abs(ref)))
    d = np.abs(np.diag(ref))
    scale[np.diag_indices(2)] = np.where(d > 0, d, scale[0, 0])
    return 100.0 * (est - ref) / scale


def _design(z: np.ndarray, zd: np.ndarray) -> np.ndarray:
    """Regressor of the reduced equations, shape (2n, 18), ``f = -(c + K z + R ż + ...)``.

    Unknowns: ``c1, c2, K11, K12, K22, R11, R12, R22`` (the impedance), then the second-order
    terms that keep the record's finite motion from biasing it: the cubic potential
    ``V3 = a z1³ + b z1² z2 + c z1 z2² + d z2³`` (4) and the configuration dependence of the
    damping, ``R(z) = R + z1 R_1 + z2 R_2`` with symmetric ``R_1``, ``R_2`` (6).
    """
    n = z.shape[0]
    X = np.zeros((2, n, 18))
    X[0, :, 0] = -1.0
    X[1, :, 1] = -1.0
    for col, (i, j) in enumerate(_SYM):
        for off, x in ((2, z), (5, zd)):
            X[i, :, off + col] -= x[:, j]
            if i != j:
                X[j, :, off + col] -= x[:, i]
    z1, z2 = z[:, 0], z[:, 1]
    X[0, :, 8] -= 3 * z1 * z1
    X[0, :, 9] -= 2 * z1 * z2
    X[1, :, 9] -= z1 * z1
    X[0, :, 10] -= z2 * z2
    X[1, :, 10] -= 2 * z1 * z2
    X[1, :, 11] -= 3 * z2 * z2
    for k in range(2):
        for col, (i, j) in enumerate(_SYM):
            c = 12 + 3 * k + col
            X[i, :, c] -= z[:, k] * zd[:, j]
            if i != j:
                X[j, :, c] -= z[:, k] * zd[:, i]
    return X.reshape(2 * n, 18)


def seat_input(mechanism: Mechanism) -> np.ndarray:
    """The reduced force per unit seat acceleration at ``q0``.

    Parameters
    ----------
    mechanism : Mechanism

    Returns
    -------
    ndarray of shape (2, 3)
        ``b``, N m per m/s^2, columns the world axes of the seat acceleration
        (``M_z z̈ + R_z ż + K_z z = b a_seat`` to first order).
    """
    model = mechanism.model
    data = model.createData()
    q0 = mechanism.q0()
    N = tangent_map(mechanism, q0)
    b = np.zeros((2, 3))
    with gravity_workspace(model):
        for j in range(3):
            model.gravity.linear = np.eye(3)[j]
            b[:, j] = N.T @ pin.computeGeneralizedGravity(model, data, q0)
    return b


def _simulated_instruments(M, K, R, b, time, seat_acceleration):
    """Noise-free ``(z, ż)`` of the linear reduced model driven by the measured seat
    acceleration (zero-order hold), shapes (n, 2) each: the instruments of the refined
    instrumental-variable step. None if the model is not stable."""
    from scipy.signal import cont2discrete

    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Minv @ K, -Minv @ R]])
    if np.max(np.linalg.eigvals(A).real) >= 0:
        return None
    B = np.vstack([np.zeros((2, 3)), Minv @ b])
    dt = float(np.median(np.diff(time)))
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(4), np.zeros((4, 3))), dt, method="zoh")
    x = np.zeros(4)
    out = np.empty((time.size, 4))
    u = seat_acceleration - seat_acceleration[:1]
    for i in range(time.size):
        out[i] = x
        x = Ad @ x + Bd @ u[i]
    return out[:, :2], out[:, 2:]


def seat_acceleration_from_position(time: np.ndarray, position: np.ndarray, window: float = 0.05) -> np.ndarray:
    """The seat acceleration from the seat position channel, for the instruments.

    Second derivative by a Savitzky-Golay filter (polynomial order 4 over ``window``). The
    seat position sensor's noise is independent of the seat accelerometer's, which enters the
    projected equations (as the inertial load ``b a_seat``); instruments driven by the
    accelerometer carry that same noise and bias the instrumental-variable estimate (+4 % on
    ``K[coll, grip]`` and ``K[grip, grip]`` at ``high`` noise on the female case,
    docs/identifiability.md).

    Parameters
    ----------
    time : ndarray of shape (n,)
        s, uniform.
    position : ndarray of shape (n, 3)
        m, the seat's position, world frame.
    window : float
        s, the filter's length (at least 7 samples).

    Returns
    -------
    ndarray of shape (n, 3)
        m/s^2.
    """
    from scipy.signal import savgol_filter

    dt = float(np.median(np.diff(time)))
    m = max(7, int(round(window / dt)) | 1)
    return savgol_filter(np.asarray(position, dtype=float), m, 4, deriv=2, delta=dt, axis=0)


def identify_impedance(mechanism: Mechanism, motion, trim: float = 1.0, blocks: int = 10,
                       estimator: str = "iv", progress=None, extra=None, forces=None,
                       instrument_input: np.ndarray | None = None, order: str = "auto",
                       covariance: str = "iv", band_hz: float | None = None,
                       weighting: str | None = None, coupling: str | None = None) -> Impedance:
    """Estimate the reduced stiffness and damping from a motion (module docstring).

    The fit with the second-order terms (cubic potential, configuration-dependent damping) is
    taken unless it is much less precise than the first-order one (a standard error of an
    entry of ``K_z`` or ``R_z`` more than 3 times larger: a record too short or too noisy to
    carry the extra terms), in which case the first-order fit is returned (``method`` then
    ends in ``-linear``).

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective the motion was reconstructed on.
    motion : Motion
        ``q``, ``v``, ``a`` of shape (n, 8) (rad, rad/s, rad/s^2) relative to the seat,
        ``seat_acceleration`` (n, 3) m/s^2 world, on ``time`` (n,) s.
    trim : float
        s, start-up discarded.
    blocks : int
        Contiguous blocks of the jackknife.
    estimator : {'iv', 'ls'}
        Instrumental variables (default) or least squares.
    progress : optional
        Passed on.
    extra : ndarray of shape (2, n_kept, m), optional
        Extra columns of the projected forces (N m per unit coefficient, on the samples after
        ``trim``) whose effect on the impedance is returned as ``response`` (e.g. the inertial
        regressor, :func:`pilotdyn.estimation.inertia.reduced_inertia_regressor`).
    forces : ndarray of shape (n_kept, 2), optional
        The projected forces (:func:`reduced_forces` on the samples after ``trim``) when
        already made.
    instrument_input : ndarray of shape (n, 3), optional
        m/s^2, world frame: the seat acceleration that drives the instruments' model
        (default: ``motion.seat_acceleration``, the one in the equations). An acceleration
        measured independently of the seat accelerometer (:func:`seat_acceleration_from_position`)
        keeps the accelerometer's noise, which is in the equations, out of the instruments.
    covariance : {'iv', 'jackknife'}
        The correlation of :attr:`Impedance.covariance` (its diagonal is the reported standard
        errors either way): ``iv`` (default) the instrumental-variable formula's, for white
        residuals; ``jackknife`` the delete-one-block jackknife's, which also carries the
        coloured residuals of a reconstructed motion (the several-record estimator's, with 30
        blocks: with the IV correlation the stack's reduced chi-square on clean records of the
        female case averaged 2.2 and called 6 of 20 inconsistent, with it 0.95 and none).
    band_hz : float, optional
        Hz: the projected forces, the regressors and the instruments all low-passed alike at
        this frequency (zero phase, 4th order; the equations are linear in the unknowns, so
        this leaves them unchanged and removes the noise of the differentiated accelerations
        above the excitation), 0.5 s dropped at either end. Default: ``motion.band_hz`` (the
        gyroscope motion's: the seat excitation's band, :func:`pilotdyn.estimation.smoother.excitation_band`),
        none for a motion without one.
    weighting : {'none', 'noise'}, optional
        ``noise`` (the default for a motion with a band whose accelerations are the differentiated
        rates, the gyroscope motion; not for accelerations from the accelerometers, source
        ``...+acc``, whose noise is another; :func:`default_weighting`): the first-order
        fit with each equation weighted per frequency by the inverse of its residual's modelled
        noise, the coupling (``K[01]``, ``R[01]``) read as ``coupling`` says
        (:func:`_identify_impedance_weighted`; ``order`` is then not used). ``none`` (the
        default otherwise): every frequency of the band weighted alike, the coupling from both
        equations.
    coupling : {'collective', 'both'}, optional
        Of the noise-weighted fit: the coupling read from the collective equation alone
        (``K``, ``R`` fitted non-symmetric) or from both equations (symmetric). Default
        (:func:`default_coupling`): ``collective`` while the motion's collective coordinate is
        the collective sensor's (``motion.collective_share`` at least
        :data:`COLLECTIVE_SHARE_MIN` = 0.95, or unknown), ``both`` for gyroscopes so good that
        they carry it (then the grip equation, whose regressors and residual share the
        gyroscopes' errors, is precise enough to add to the coupling; the method name ends in
        ``-coupling-both``).
    order : {'auto', 'second', 'first'}
        ``auto``: the rule above; ``second`` / ``first``: that fit (the several-record
        estimator takes the first-order one on noisy records: the second-order regressors,
        products of the noisy ``z``, ``ż``, bias it, -11 % on the grip stiffness at ``high``
        and -0.8 % at ``low`` on the female case, against -0.4 % and -0.2 % first order).

    Returns
    -------
    Impedance
    """
    if band_hz is None:
        band_hz = getattr(motion, "band_hz", None)
    if weighting is None:
        weighting = default_weighting(motion, band_hz)
    if weighting not in ("none", "noise"):
        raise PilotdynError(f"impedance weighting must be 'none' or 'noise', got {weighting!r}")
    if weighting == "noise":
        if band_hz is None:
            raise PilotdynError("the noise-weighted impedance fit needs the motion's band (a gyroscope motion's "
                                "band_hz, or band_hz=)")
        if estimator != "iv":
            raise PilotdynError("the noise-weighted impedance fit is an instrumental-variable fit (estimator 'iv')")
        coupling = default_coupling(motion) if coupling is None else coupling
        if coupling not in ("collective", "both"):
            raise PilotdynError(f"impedance coupling must be 'collective' or 'both', got {coupling!r}")
        return _identify_impedance_weighted(mechanism, motion, trim, blocks, progress,
                                            {} if forces is None else {"f": np.asarray(forces, dtype=float)},
                                            extra, instrument_input, covariance, band_hz, coupling=coupling)
    if order not in ("auto", "second", "first"):
        raise PilotdynError(f"impedance order must be 'auto', 'second' or 'first', got {order!r}")
    if covariance not in ("iv", "jackknife"):
        raise PilotdynError(f"impedance covariance must be 'iv' or 'jackknife', got {covariance!r}")
    # the projection of each sample, made once for both fits
    forces = {} if forces is None else {"f": np.asarray(forces, dtype=float)}
    if order == "second":
        return _identify_impedance(mechanism, motion, trim, blocks, estimator, progress, NU, forces, extra,
                                   instrument_input, covariance, band_hz)
    linear = _identify_impedance(mechanism, motion, trim, blocks, estimator, progress, 8, forces, extra,
                                 instrument_input, covariance, band_hz)
    if order == "first":
        from dataclasses import replace

        return replace(linear, method=linear.method + "-linear")
    full = _identify_impedance(mechanism, motion, trim, blocks, estimator, progress, NU, forces, extra,
                               instrument_input, covariance, band_hz)
    se_full = np.r_[full.stiffness_stderr.ravel(), full.damping_stderr.ravel()]
    se_lin = np.r_[linear.stiffness_stderr.ravel(), linear.damping_stderr.ravel()]
    if np.all(np.isfinite(se_full)) and np.all(se_full <= 3.0 * se_lin):
        return full
    from dataclasses import replace

    return replace(linear, method=linear.method + "-linear")


def default_weighting(motion, band_hz: float | None = None) -> str:
    """The impedance fit :func:`identify_impedance` takes by default for a motion.

    Parameters
    ----------
    motion : Motion
        Its ``band_hz`` and ``source`` decide (its ``collective_share`` chooses the coupling,
        :func:`default_coupling`).
    band_hz : float, optional
        Hz, instead of ``motion.band_hz``.

    Returns
    -------
    str
        ``noise`` for a motion with a band whose accelerations are the differentiated rates
        (source without ``+acc``); else ``none``.
    """
    # the noise model is the gyroscope motion's (differentiated rates and collective angle);
    # accelerations from the accelerometers ("+acc") have another, and the weights built on
    # the first made their fit scatter more (K[01] SD 8 -> 14 %, bench/offdiag.py accelerometers)
    band = getattr(motion, "band_hz", None) if band_hz is None else band_hz
    return "noise" if band is not None and "+acc" not in getattr(motion, "source", "") else "none"


def default_coupling(motion) -> str:
    """Where the noise-weighted impedance fit reads the coupling from, by default.

    Parameters
    ----------
    motion : Motion
        Its ``collective_share`` decides.

    Returns
    -------
    str
        ``collective`` (the collective equation alone) while the collective coordinate is the
        collective sensor's (``collective_share`` at least :data:`COLLECTIVE_SHARE_MIN`, or
        unknown); ``both`` (both equations) for gyroscopes good enough to carry it.
    """
    # with the MTx's gyroscopes the grip equation's coupling carries their errors in its
    # regressors and its residual alike (R[10] +40 %); with gyroscopes ten times better the
    # collective-only coupling is the worse (K[01] SD 18 against 5 %, R[01] -13 +- 47 % against
    # +10 +- 11 % at 0.01 deg/s/sqrt(Hz), bench/offdiag.py gyro-noise)
    share = getattr(motion, "collective_share", None)
    return "collective" if share is None or share >= COLLECTIVE_SHARE_MIN else "both"


def _identify_impedance(mechanism: Mechanism, motion, trim: float = 1.0, blocks: int = 10,
                        estimator: str = "iv", progress=None, nu: int = NU, forces=None,
                        extra=None, instrument_input: np.ndarray | None = None,
                        covariance: str = "iv", band_hz: float | None = None) -> Impedance:
    """Estimate the reduced stiffness and damping from a motion (module docstring).

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective the motion was reconstructed on.
    motion : Motion
        ``q``, ``v``, ``a`` of shape (n, 8) (rad, rad/s, rad/s^2) relative to the seat,
        ``seat_acceleration`` (n, 3) m/s^2 world, on ``time`` (n,) s.
    trim : float
        s, start-up discarded.
    blocks : int
        Contiguous blocks of the jackknife.
    estimator : {'iv', 'ls'}
        ``ls``: weighted least squares. ``iv`` (default): started from ``ls``, then two passes
        of instrumental variables whose instruments are the ``(z, ż)`` of the estimated linear
        model driven by the measured seat acceleration. A reconstructed motion carries the
        measurement noise into the regressors ``z, ż`` and, differentiated, into ``q̈``; least
        squares then biases ``K_z`` (errors in variables: -5 % on the grip stiffness at
        ``low`` noise in the female case, docs/identifiability.md). The instruments are
        correlated with the motion but not with the arm sensors' noise.
    progress : bool, optional
        Progress bar of the projection of the equations of motion (one per sample), on
        standard error (default: when it is a terminal).
    nu : int
        Regressors per equation: ``NU`` with the second-order terms, 8 for the first-order fit.
    forces : dict, optional
        Cache of the projected forces (key ``"f"``), filled by the first call and reused by the
        next on the same motion and ``trim``.
    extra : ndarray of shape (2, n_kept, m), optional
        Columns whose linear effect on the fit is returned as ``response``.
    instrument_input : ndarray of shape (n, 3), optional
        m/s^2, the seat acceleration driving the instruments (default the motion's).
    covariance : {'iv', 'jackknife'}
        The correlation of the returned covariance (:func:`identify_impedance`).
    band_hz : float, optional
        Hz, the low-pass applied alike to every term of the equations (:func:`identify_impedance`).

    Returns
    -------
    Impedance

    Raises
    ------
    PilotdynError
        When too few samples remain, or ``estimator`` is unknown.
    """
    if estimator not in ("iv", "ls"):
        raise PilotdynError(f"impedance estimator must be 'iv' or 'ls', got {estimator!r}")
    keep = motion.time >= motion.time[0] + trim
    n = int(keep.sum())
    if n < 4 * blocks:
        raise PilotdynError(f"the record has {n} samples after the {trim} s start-up, too few for the impedance")
    q, v, a = motion.q[keep], motion.v[keep], motion.a[keep]
    if forces is not None and "f" in forces:
        f = forces["f"]
    else:
        f = reduced_forces(mechanism, q, v, a, motion.seat_acceleration[keep], progress=progress)
        if forces is not None:
            forces["f"] = f
    z, zd = q[:, _IND], v[:, _IND]
    band = _equation_filter(motion.time, band_hz)
    X = band(_design(z, zd).reshape(2, n, NU)[:, :, :nu])
    y = band(f.T[:, :, None])[:, :, 0]                              # (2, n)
    if extra is not None:
        extra = band(np.asarray(extra, dtype=float))
    n = y.shape[1]
    if n < 4 * blocks:
        raise PilotdynError(f"the record has {n} samples after the {trim} s start-up and the band-limit's 0.5 s "
                            f"at either end ({band_hz:g} Hz), too few for the impedance")
    data = mechanism.model.createData()
    q0 = mechanism.q0()
    Nz = tangent_map(mechanism, q0)
    M = Nz.T @ pin.crba(mechanism.model, data, q0) @ Nz
    M = 0.5 * (M + M.T)
    Zi = X                                                           # instruments (LS: the regressors)
    w = np.ones(2)
    passes = 2 if estimator == "ls" else 4
    method = "reduced-equations"
    for it in range(passes):
        scale = np.linalg.norm((X * w[:, None, None]).reshape(2 * n, nu), axis=0)
        Xs = (X * w[:, None, None]).reshape(2 * n, nu) / scale
        Zs = (Zi * w[:, None, None]).reshape(2 * n, nu) / scale
        yw = (y * w[:, None]).reshape(-1)
        ZX = Zs.T @ Xs
        theta = np.linalg.solve(ZX, Zs.T @ yw) / scale
        resid = np.einsum("inp,p->in", X, theta) - y
        rms = np.sqrt(np.mean(resid**2, axis=1))
        w_used = w
        w = 1.0 / np.where(rms > 0, rms, 1.0)
        if estimator == "iv" and it >= 1:
            sim = _simulated_instruments(M, _sym(theta[2:5]), _sym(theta[5:8]), seat_input(mechanism),
                                         motion.time, motion.seat_acceleration if instrument_input is None
                                         else instrument_input)
            if sim is None:                                          # unstable first estimate: keep LS
                break
            Zi = band(_design(sim[0][keep], sim[1][keep]).reshape(2, -1, NU)[:, :, :nu])
            method = "reduced-equations-iv"
    rw = (resid * w_used[:, None]).reshape(-1)
    sigma2 = float(rw @ rw) / max(2 * n - nu, 1)
    ZXinv = np.linalg.inv(ZX)
    cov = (ZXinv @ (Zs.T @ Zs) @ ZXinv.T) / np.outer(scale, scale) * sigma2
    cov_jack = _block_jackknife(Xs.reshape(2, n, nu), Zs.reshape(2, n, nu), yw.reshape(2, n), scale, blocks)
    se = np.sqrt(np.maximum(np.diag(cov), np.diag(cov_jack)))
    K, R = _sym(theta[2:5]), _sym(theta[5:8])
    kc, rc = collective_impedance(K, R)
    se_c = _collective_stderr(theta[2:8], cov[2:8, 2:8], cov_jack[2:8, 2:8])
    response = None
    if extra is not None:
        # the last pass is linear in the forces for its weights and instruments: theta = (Z^T X)^-1 Z^T W f
        E = (np.asarray(extra, dtype=float) * w_used[:, None, None]).reshape(2 * n, -1)
        response = (np.linalg.solve(ZX, Zs.T @ E) / scale[:, None])[2:8]
    return Impedance(stiffness=K, damping=R, stiffness_stderr=_sym(se[2:5]), damping_stderr=_sym(se[5:8]),
                     static=theta[:2].copy(), mass=M,
                     collective={"stiffness": kc, "damping": rc, "stiffness_stderr": float(se_c[0]),
                                 "damping_stderr": float(se_c[1]),
                                 "meaning": "quasi-static moment about the hinge per collective rotation, "
                                            "the hand free to turn on the handle (grip condensed out)"},
                     residual_rms=rms, condition_number=float(np.linalg.cond(Xs)), n_samples=n,
                     method=method, response=response, band_hz=band_hz,
                     covariance=_scaled_covariance((cov_jack if covariance == "jackknife" else cov)[2:8, 2:8], se[2:8]))


def _block_jackknife(X: np.ndarray, Z: np.ndarray, y: np.ndarray, scale: np.ndarray, blocks: int) -> np.ndarray:
    """Delete-one-block jackknife covariance of an instrumental-variable fit over contiguous
    blocks in time (both equations of a sample together): ``X``, ``Z`` of shape (2, n, p)
    (column-scaled regressors and instruments), ``y`` (2, n), ``scale`` (p,) the columns'
    scales. Returns (p, p), in the unknowns' own units."""
    n, p = X.shape[1], X.shape[2]
    edges = np.linspace(0, n, blocks + 1).astype(int)
    jack = []
    for k in range(blocks):
        m = np.ones(n, dtype=bool)
        m[edges[k]:edges[k + 1]] = False
        Xb, Zb = X[:, m].reshape(-1, p), Z[:, m].reshape(-1, p)
        jack.append(np.linalg.solve(Zb.T @ Xb, Zb.T @ y[:, m].reshape(-1)) / scale)
    jack = np.array(jack)
    return (blocks - 1) / blocks * (jack - jack.mean(axis=0)).T @ (jack - jack.mean(axis=0))


def _collective_stderr(t6: np.ndarray, *covariances: np.ndarray) -> np.ndarray:
    """Standard errors of the stiffness and damping seen at the collective
    (:func:`collective_impedance`) by the delta method (central differences) from the entries
    ``t6 = (K00 K01 K11 R00 R01 R11)`` and their (6, 6) covariances: the largest over them.
    Returns shape (2,)."""
    G = np.zeros((2, 6))
    for j in range(6):
        h = 1e-6 * max(abs(t6[j]), 1e-3)
        e = np.zeros(6)
        e[j] = h
        G[:, j] = (np.array(collective_impedance(_sym((t6 + e)[:3]), _sym((t6 + e)[3:])))
                   - np.array(collective_impedance(_sym((t6 - e)[:3]), _sym((t6 - e)[3:])))) / (2 * h)
    return np.sqrt(np.max([np.diag(G @ c @ G.T) for c in covariances], axis=0))


def _asymmetric_design(z: np.ndarray, zd: np.ndarray) -> np.ndarray:
    """Regressor of the first-order reduced equations with ``K`` and ``R`` not symmetric (each
    equation its own row of them), shape (2, n, 10): ``f = -(c + K z + R ż)``, columns
    ``c0 c1 K00 K01 K10 K11 R00 R01 R10 R11``."""
    n = z.shape[0]
    X = np.zeros((2, n, 10))
    X[0, :, 0] = X[1, :, 1] = -1.0
    for off, x in ((2, z), (6, zd)):
        X[0, :, off], X[0, :, off + 1] = -x[:, 0], -x[:, 1]
        X[1, :, off + 2], X[1, :, off + 3] = -x[:, 0], -x[:, 1]
    return X


#: of the asymmetric unknowns without the static terms (K00 K01 K10 K11 R00 R01 R10 R11): the
#: impedance (K00 K01 K11 R00 R01 R11) with the coupling of the collective equation
_FROM_COLLECTIVE = np.array([0, 1, 3, 4, 5, 7])

#: the gyroscope motion's collective share (``Motion.collective_share``) below which the
#: noise-weighted fit reads the coupling from both equations (:func:`default_coupling`): on the
#: virtual measured test (10 seeds, bench/offdiag.py gyro-noise) the share is 0.99 with the MTx's
#: gyroscopes (0.1 deg/s/sqrt(Hz)), where the collective-only coupling has the smaller RMS error
#: (R[01] 41 against 62 %), and 0.91 at 0.03, 0.56 at 0.01, 0.17 at 0.003, where the
#: both-equation coupling has (K[01] 7 against 18 %, R[01] 27 against 37 % at 0.03)
COLLECTIVE_SHARE_MIN = 0.95


def _noise_density(x: np.ndarray, rate: float, band_hz: float) -> float:
    """RMS amplitude density of ``x``'s white noise (arbitrary but common scale), from its
    Welch spectrum between ``max(1.1 band_hz, 0.26 rate)`` and ``0.38 rate`` (above the
    excitation, below the import's anti-alias cut-off)."""
    from scipy.signal import welch

    lo, hi = max(1.1 * band_hz, 0.26 * rate), 0.38 * rate
    if not lo < hi:
        raise PilotdynError(f"the noise-weighted impedance fit measures the noise between 1.1 times the band "
                            f"({band_hz:g} Hz) and 0.38 times the sample rate ({rate:g} Hz): no such band")
    f, p = welch(x - x.mean(), fs=rate, nperseg=min(x.size, 512))
    k = (f > lo) & (f < hi)
    return float(np.sqrt(np.mean(p[k]))) if k.any() else 0.0


def _identify_impedance_weighted(mechanism: Mechanism, motion, trim: float, blocks: int, progress,
                                 forces: dict, extra, instrument_input, covariance: str,
                                 band_hz: float, passes: int = 6, low_hz: float = 0.3,
                                 coupling: str = "collective") -> Impedance:
    """The reduced equations' instrumental-variable fit weighted per frequency by each
    equation's noise (``identify_impedance(weighting="noise")``).

    On a gyroscope motion the two equations' residual noise has known shapes: the collective
    equation's is the collective sensor's white angle noise ``s_c`` through the collective's
    dynamic stiffness, ``|Z_cc(ω)| s_c`` (``Z = K - ω² M + iω R``), which grows as ω² above the
    collective's resonance; the grip equation's is the integrated gyroscopes' noise ``s_u/ω``
    through ``|Z_gg(ω)|``; each also gets the other coordinate's noise through the coupling
    ``|Z_cg(ω)|``. Every term of equation ``i`` (forces, regressors, instruments) is multiplied
    in the frequency domain by ``1/√S_i(ω)`` between ``low_hz`` and ``band_hz`` (0 outside), the
    ``Z`` from the previous pass's estimate; the noise densities ``s_c``, ``s_u`` are the motion's
    own collective coordinate's and grip rate's above the band (:func:`_noise_density`). The
    weighting is linear and the same on every term, so it leaves the unknowns unchanged.

    The coupling (``K[01]``, ``R[01]``) is taken from the collective equation alone: ``K`` and
    ``R`` are fitted non-symmetric (:func:`_asymmetric_design`) and the grip equation's own
    ``K[10]``, ``R[10]`` left out. In the grip equation the coordinate, its rate and its
    acceleration are all the same gyroscopes' integral and derivative: their errors are one
    error, which the instruments do not remove (``R[10]`` +40 % on the virtual measured test);
    in the collective equation the grip regressors' noise (the gyroscopes') is independent of
    the residual's (the collective sensor's). Measured on the virtual measured test (true
    clock, 6 seeds, ``bench/offdiag.py weighted``): the per-record scatter of every entry falls
    (K[01] 34 → 23 %, R[01] 72 → 27 %, R[00] 13 → 1.6 %, K[00] 1.4 → 0.3 %) without a bias.

    First order only (the second-order terms' products of noisy coordinates are not weighted
    consistently). Standard errors: the larger of the instrumental-variable formula's on the
    weighted (whitened) equations and a delete-one-block jackknife, as the unweighted fit.
    The first 0.5 s after ``trim`` and the last 1 s are left out (the weighting's wrap-around).
    """
    keep = motion.time >= motion.time[0] + trim
    n = int(keep.sum())
    rate = 1.0 / float(np.median(np.diff(motion.time)))
    edge = int(round(rate))
    if n - 2 * edge < 4 * blocks:
        raise PilotdynError(f"the record has {n} samples after the {trim} s start-up, too few for the "
                            f"noise-weighted impedance (1 s is left out at either end)")
    # start: the unweighted first-order fit on the band-limited equations (it checks the band,
    # fills the projected forces' cache and gives M_z)
    start = _identify_impedance(mechanism, motion, trim, blocks, "iv", progress, 8, forces, None,
                                instrument_input, "iv", band_hz)
    f, M = forces["f"], start.mass
    q, v = motion.q[keep], motion.v[keep]
    b = seat_input(mechanism)
    if coupling == "collective":
        def design(z, zd):                                           # K00 K01 K10 K11 R00 R01 R10 R11
            return _asymmetric_design(z, zd)[:, :, 2:]               # (the weighting removes the constant)

        def stiffness_damping(th):
            return _sym(th[[0, 1, 3]]), _sym(th[[4, 5, 7]])
        idx = _FROM_COLLECTIVE
    else:
        def design(z, zd):                                           # K00 K01 K11 R00 R01 R11
            return _design(z, zd).reshape(2, z.shape[0], NU)[:, :, 2:8]

        def stiffness_damping(th):
            return _sym(th[:3]), _sym(th[3:6])
        idx = np.arange(6)
    X0 = design(q[:, _IND], v[:, _IND])
    nu = X0.shape[2]
    s_c = _noise_density(q[:, COLLECTIVE], rate, band_hz)
    s_u = _noise_density(v[:, GRIP], rate, band_hz)
    freqs = np.fft.rfftfreq(n, 1.0 / rate)
    w = 2.0 * np.pi * np.maximum(freqs, 1e-9)
    inside = (freqs >= low_hz) & (freqs <= band_hz)
    sl = slice(edge, n - edge)

    def weighting(theta):
        K, R = stiffness_damping(theta)
        zcc = np.abs(K[0, 0] - M[0, 0] * w**2 + 1j * w * R[0, 0])
        zgg = np.abs(K[1, 1] - M[1, 1] * w**2 + 1j * w * R[1, 1])
        zcg = np.abs(K[0, 1] - M[0, 1] * w**2 + 1j * w * R[0, 1])
        s_g2 = (s_u / w) ** 2                                        # the grip coordinate's noise
        W = np.vstack([1.0 / np.sqrt(zcc**2 * s_c**2 + zcg**2 * s_g2 + 1e-300),
                       1.0 / np.sqrt(zgg**2 * s_g2 + zcg**2 * s_c**2 + 1e-300)])
        W[:, ~inside] = 0.0
        W /= np.sqrt(np.mean(W**2, axis=1, keepdims=True))

        def apply(x):                                                # x: (2, n, m)
            return np.fft.irfft(np.fft.rfft(x, axis=1) * W[:, :, None], n=n, axis=1)[:, sl]
        return apply

    K0, R0 = start.stiffness, start.damping
    theta = (np.r_[K0[0, 0], K0[0, 1], K0[1, 0], K0[1, 1], R0[0, 0], R0[0, 1], R0[1, 0], R0[1, 1]]
             if coupling == "collective" else np.r_[K0[0, 0], K0[0, 1], K0[1, 1], R0[0, 0], R0[0, 1], R0[1, 1]])
    u_in = motion.seat_acceleration if instrument_input is None else instrument_input
    y0 = f.T[:, :, None]
    bar = progress_bar(float(passes), progress, desc="impedance (noise-weighted)", unit="passes")
    with bar:
        for _ in range(passes):
            sim = _simulated_instruments(M, *stiffness_damping(theta), b, motion.time, u_in)
            if sim is None:                                          # not a stable arm: keep the unweighted fit
                from dataclasses import replace

                return replace(start, method=start.method + "-linear (noise weighting left: unstable estimate)")
            apply = weighting(theta)
            X, y, Z = apply(X0), apply(y0)[:, :, 0], apply(design(sim[0][keep], sim[1][keep]))
            m = X.shape[1]
            scale = np.linalg.norm(X.reshape(2 * m, nu), axis=0)
            Xs, Zs, ys = X.reshape(2 * m, nu) / scale, Z.reshape(2 * m, nu) / scale, y.reshape(-1)
            ZX = Zs.T @ Xs
            theta = np.linalg.solve(ZX, Zs.T @ ys) / scale
            bar.update(1)
    resid = np.einsum("inp,p->in", X, theta) - y
    rms = np.sqrt(np.mean(resid**2, axis=1))
    # the two equations are separate blocks of the asymmetric fit: each its own residual variance
    wr = 1.0 / np.where(rms > 0, rms, 1.0)
    Zw = (Z * wr[:, None, None]).reshape(2 * m, nu) / scale
    Xw = (X * wr[:, None, None]).reshape(2 * m, nu) / scale
    ZXw = Zw.T @ Xw
    ZXinv = np.linalg.inv(ZXw)
    cov = (ZXinv @ (Zw.T @ Zw) @ ZXinv.T) / np.outer(scale, scale)
    cov_jack = _block_jackknife(Xs.reshape(2, m, nu), Zs.reshape(2, m, nu), ys.reshape(2, m), scale, blocks)
    se = np.sqrt(np.maximum(np.diag(cov), np.diag(cov_jack)))[idx]
    t6 = theta[idx]
    K, R = _sym(t6[:3]), _sym(t6[3:])
    kc, rc = collective_impedance(K, R)
    c6, j6 = cov[np.ix_(idx, idx)], cov_jack[np.ix_(idx, idx)]
    se_c = _collective_stderr(t6, c6, j6)
    response = None
    if extra is not None:
        E = apply(np.asarray(extra, dtype=float)).reshape(2 * m, -1)
        response = (np.linalg.solve(ZX, Zs.T @ E) / scale[:, None])[idx]
    return Impedance(stiffness=K, damping=R, stiffness_stderr=_sym(se[:3]), damping_stderr=_sym(se[3:]),
                     static=start.static.copy(), mass=M,
                     collective={"stiffness": kc, "damping": rc, "stiffness_stderr": float(se_c[0]),
                                 "damping_stderr": float(se_c[1]),
                                 "meaning": "quasi-static moment about the hinge per collective rotation, "
                                            "the hand free to turn on the handle (grip condensed out)"},
                     residual_rms=rms, condition_number=float(np.linalg.cond(Xs)), n_samples=m,
                     method="reduced-equations-iv-noise-weighted" + ("" if coupling == "collective" else
                                                                     "-coupling-both"),
                     response=response, band_hz=band_hz,
                     covariance=_scaled_covariance(j6 if covariance == "jackknife" else c6, se))


def _equation_filter(time: np.ndarray, band_hz: float | None):
    """The filter applied alike to the projected forces, the regressors and the instruments
    (``band_hz``: a zero-phase 4th-order Butterworth low-pass; the fit's equations are linear
    in the unknowns, so filtering every term of them leaves the unknowns unchanged while it
    removes the noise the differentiated accelerations carry above the band), and the samples
    within 0.5 s of either end dropped (the filter's start and end). ``None``: the identity.
    Applied on axis 1 of arrays of shape (2, n, m)."""
    if band_hz is None:
        return lambda x: x
    from scipy.signal import butter, sosfiltfilt

    rate = 1.0 / float(np.median(np.diff(time)))
    if not 0.0 < band_hz < 0.5 * rate:
        raise PilotdynError(f"impedance band must be between 0 and {0.5 * rate:g} Hz (half the sample rate), "
                            f"got {band_hz}")
    sos = butter(4, band_hz, fs=rate, output="sos")
    edge = int(round(0.5 * rate))

    def band(x):
        return sosfiltfilt(sos, x, axis=1)[:, edge:x.shape[1] - edge]
    return band


def _scaled_covariance(cov: np.ndarray, se: np.ndarray) -> np.ndarray:
    """``cov``'s correlation with the standard deviations ``se``."""
    d = np.sqrt(np.diag(cov))
    d = np.where(d > 0, d, 1.0)
    corr = cov / np.outer(d, d)
    return corr * np.outer(se, se)


def format_impedance(entry: dict, indent: str = "  ") -> str:
    """The ``impedance`` entry of RESULT.json as text lines (value ± stderr, error with the truth).

    Parameters
    ----------
    entry : dict
        :meth:`Impedance.to_dict` output.
    indent : str
        Prefix of every line.

    Returns
    -------
    str
        Lines joined by newlines, no trailing newline.
    """
    names = entry["coordinates"]
    band = entry.get("band_hz")
    lines = [f"{indent}impedance at the reference posture on z = ({', '.join(names)}), "
             f"method {entry['method']}" + (f" (equations low-passed at {band:.3g} Hz)" if band else "")
             + f", condition number {entry['condition_number']:.3g}:"]
    err = entry.get("error_percent")
    for key, sym, unit in (("stiffness", "K", "N m/rad"), ("damping", "R", "N m s/rad")):
        for i, j in ((0, 0), (0, 1), (1, 1)):
            v, s = entry[key][i][j], entry[f"{key}_stderr"][i][j]
            label = f"{sym}[{names[i]}, {names[j]}]"
            line = f"{indent}  {label:<26}{v:>11.5g} ± {s:<9.2g} {unit:<10}"
            model = entry.get(f"{key}_stderr_model")
            if model is not None:
                line += f" (body model ± {model[i][j]:.2g})"
            if err is not None:
                line += f"  (imposed {entry['imposed'][key][i][j]:.5g}, {err[key][i][j]:+.3f} %)"
            lines.append(line)
    c = entry["collective"]
    line = (f"{indent}  at the collective (grip free): k {c['stiffness']:.5g} ± {c['stiffness_stderr']:.2g} N m/rad, "
            f"r {c['damping']:.5g} ± {c['damping_stderr']:.2g} N m s/rad")
    if err is not None:
        line += (f"  (imposed {entry['imposed']['collective']['stiffness']:.5g} / "
                 f"{entry['imposed']['collective']['damping']:.5g}; {err['collective']['stiffness']:+.3f} % / "
                 f"{err['collective']['damping']:+.3f} %)")
    lines.append(line)
    return "\n".join(lines)
