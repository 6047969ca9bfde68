"""The arm-collective mechanism (paper Section 2.3, Table 3; ``docs/mechanism.md``) on Pinocchio.

Topology, all in the seat frame (which translates with the shaker and never rotates)::

    seat --shoulder_x--shoulder_y--shoulder_z-- upper_arm --elbow_z-- forearm
         --wrist_x--wrist_y-- hand --grip-- handle  ==weld==  collective (on its hinge)
    seat --collective-- collective

Joint coordinates (the constitutive laws act on the first six)::

    q = [shoulder_x, shoulder_y, shoulder_z, elbow_z, wrist_x, wrist_y, grip, collective]

Shoulder: successive body-fixed rotations about X, Y, Z of the shoulder joint frame; elbow:
rotation about Z; wrist: X then Y. All are zero in the initial configuration.

The grasp (5 constraints: the hand may only turn about the handle axis) is written as an
extra revolute *grip* joint on the hand, about the handle axis, whose child body (the
collective's grip head, a real mass) is closed on the collective lever by a 6D weld,
``pinocchio.RigidConstraintModel(CONTACT_6D)``. Pinocchio's loop constraints are 3D or 6D only;
this formulation gives exactly the 5 constraints of the grasp, and because the grip head's
mass belongs to the collective, nothing fictitious (no massless body) enters the dynamics.
The mechanism has 8 coordinates, 6 closure equations and 2 degrees of freedom.

Joint frames (initial configuration, see :func:`place_arm`):

* shoulder: x along the upper arm (shoulder to elbow), z normal to the plane of upper arm
  and forearm (the elbow's flexion axis, positive when flexion increases), y = z × x;
* elbow: x along the forearm (elbow to wrist), z as the shoulder's, y = z × x;
* wrist: z along the hand (wrist centre to the handle axis), the blocked rotation; x
  parallel to the handle axis (power grip: flexion-extension), y = z × x (deviation);
* grip: x along the handle axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv

from ..errors import ConfigurationError
from .anthropometry import ArmSegments
from .cockpit import Cockpit

__all__ = ["ArmPose", "Mechanism", "place_arm", "build_mechanism", "COORDINATES", "LAW_COORDINATES",
           "STANDARD_GRAVITY"]

STANDARD_GRAVITY = 9.80665

COORDINATES = ("shoulder_x", "shoulder_y", "shoulder_z", "elbow_z", "wrist_x", "wrist_y",
               "grip", "collective")
LAW_COORDINATES = COORDINATES[:6]
N_LAW = 6
GRIP, COLLECTIVE = 6, 7

# deg, default angle between the hand's long axis and the handle axis: the power grip holds
# the handle obliquely across the palm (Napier 1956), not square to the hand; see
# docs/mechanism.md for what this angle does to the second linearised mode
GRIP_ANGLE_DEG = 60.0
GRIP_ANGLE = float(np.deg2rad(GRIP_ANGLE_DEG))  # rad, the same


@dataclass(frozen=True)
class ArmPose:
    """Initial (seated, hand on the handle) configuration of the arm, seat frame.

    Attributes
    ----------
    shoulder, elbow, wrist, handle : ndarray of shape (3,)
        m, joint centres and the handle point.
    shoulder_frame, elbow_frame, wrist_frame, grip_frame, hinge_frame : ndarray of shape (3, 3)
        Rotation matrices, joint frame to seat frame (columns are the frame's axes).
    grip_offset : float
        m, wrist centre to the handle axis.
    wrist_bend : float
        rad, angle between forearm and hand in the initial configuration.
    grip_angle : float
        rad, angle between the hand's long axis and the handle axis it was placed with.
    """

    shoulder: np.ndarray
    elbow: np.ndarray
    wrist: np.ndarray
    handle: np.ndarray
    shoulder_frame: np.ndarray
    elbow_frame: np.ndarray
    wrist_frame: np.ndarray
    grip_frame: np.ndarray
    hinge_frame: np.ndarray
    grip_offset: float
    wrist_bend: float
    grip_angle: float = GRIP_ANGLE


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = np.linalg.norm(v)
    if n < 1e-9:
        raise ConfigurationError(f"degenerate arm geometry: {what} is undefined")
    return v / n


def _frame(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Right-handed rotation with x as given and z made orthogonal to it."""
    x = x / np.linalg.norm(x)
    z = z - (z @ x) * x
    z = z / np.linalg.norm(z)
    return np.column_stack([x, np.cross(z, x), z])


def place_arm(segments: ArmSegments, cockpit: Cockpit, grip_offset: float | None = None,
              grip_angle: float = GRIP_ANGLE) -> ArmPose:
    """Seated initial configuration: hand on the handle, elbow bent.

    The wrist centre lies at ``grip_offset`` from the handle point; the hand's long axis
    (wrist centre to handle point) makes the angle ``grip_angle`` with the handle axis
    (default ``GRIP_ANGLE_DEG``, 60 deg: the oblique power grip, the handle across the palm;
    90 deg puts the hand square to the handle) and is, on that cone, the direction closest to
    the forearm's (wrist as close to neutral as the grip allows); the elbow lies on its swivel circle towards ``cockpit.elbow_hint``.
    The conditions are solved by fixed-point iteration.

    Parameters
    ----------
    segments : ArmSegments
    cockpit : Cockpit
    grip_offset : float, optional
        m, wrist centre to handle point; default the hand's centre-of-mass distance.
    grip_angle : float
        rad, angle between the hand's long axis and the handle axis.

    Returns
    -------
    ArmPose

    Raises
    ------
    ConfigurationError
        When the hand cannot reach the handle or the arm would be fully stretched.
    """
    coll = cockpit.collective
    S = cockpit.shoulder
    H = coll.handle_point
    a = coll.handle_axis
    Lu, Lf = segments.upper_arm.length, segments.forearm.length
    d = float(segments.hand.com[0]) if grip_offset is None else float(grip_offset)
    if not np.isfinite(d) or d <= 0.0:
        raise ConfigurationError(f"arm.grip_offset must be positive, got {d}")

    if not (np.deg2rad(10.0) <= grip_angle <= np.deg2rad(90.0)):
        raise ConfigurationError(f"arm.grip_angle must be within 10 and 90 deg, got {np.rad2deg(grip_angle):.1f}")

    def on_cone(v, what):
        return np.cos(grip_angle) * a + np.sin(grip_angle) * _unit(v - (v @ a) * a, what)

    u_h = on_cone(H - S, "hand direction (shoulder on the handle axis)")
    hint = cockpit.elbow_hint / np.linalg.norm(cockpit.elbow_hint)
    for _ in range(100):
        W = H - d * u_h
        D = np.linalg.norm(W - S)
        if not (abs(Lu - Lf) + 1e-3 < D < Lu + Lf - 1e-3):
            raise ConfigurationError(
                f"the hand cannot reach the collective handle: shoulder to wrist {D:.3f} m, "
                f"arm reach {Lu + Lf:.3f} m (cockpit.shoulder, cockpit.collective)")
        e = (W - S) / D
        along = (Lu**2 - Lf**2 + D**2) / (2.0 * D)
        radius = np.sqrt(Lu**2 - along**2)
        n = _unit(hint - (hint @ e) * e, "elbow direction (cockpit.elbow_hint along the arm)")
        E = S + along * e + radius * n
        u_f = (W - E) / Lf
        new = on_cone(u_f, "hand direction (forearm along the handle axis)")
        if np.linalg.norm(new - u_h) < 1e-14:
            u_h = new
            break
        u_h = new
    W = H - d * u_h
    x_u = (E - S) / Lu
    x_f = (W - E) / Lf
    z = np.cross(x_u, x_f)
    if np.linalg.norm(z) < 1e-6:
        raise ConfigurationError("the elbow is fully stretched in the initial configuration")
    shoulder_frame = _frame(x_u, z)
    elbow_frame = _frame(x_f, z)
    # wrist: z along the hand; x, the flexion axis, parallel to the handle axis (power grip:
    # the handle lies across the palm, along the wrist's flexion-extension axis)
    zw = u_h
    xw = _unit(a - (a @ zw) * zw, "wrist flexion axis")
    grip_frame = _frame(a, u_h)
    wrist_frame = np.column_stack([xw, np.cross(zw, xw), zw])
    hinge_frame = _frame(coll.lever_direction, coll.hinge_axis)
    bend = float(np.arccos(np.clip(x_f @ u_h, -1.0, 1.0)))
    return ArmPose(shoulder=S, elbow=E, wrist=W, handle=H, shoulder_frame=shoulder_frame,
                   elbow_frame=elbow_frame, wrist_frame=wrist_frame, grip_frame=grip_frame,
                   hinge_frame=hinge_frame, grip_offset=d, wrist_bend=bend, grip_angle=float(grip_angle))


@dataclass(frozen=True)
class Mechanism:
    """Pinocchio model of the arm on the collective, with its closure.

    Attributes
    ----------
    model : pinocchio.Model
        Fixed base = seat frame. ``model.gravity`` is overwritten by simulations (the seat's
        acceleration enters as a fictitious gravity, exact since the seat only translates).
    constraint : pinocchio.RigidConstraintModel
        6D weld of the grip head on the collective lever.
    pose : ArmPose or None
        pilotdyn's placement; None for an arm model read from elsewhere
        (:func:`pilotdyn.model.osim_arm.osim_mechanism`).
    segments : ArmSegments or None
    cockpit : Cockpit or None
    body_joints : dict
        Pinocchio joint index carrying each body: upper_arm, forearm, hand, handle, collective
        (and, for a model read from an .osim file, its own body names too).
    body_placements : dict of str to pinocchio.SE3
        Body frame in the frame of the joint that carries it, for the bodies whose frames
        differ from it (an .osim model's bodies); absent: identity (pilotdyn's mechanism, whose
        IMU offsets are given in the joint frames).
    coordinate_names : tuple of str
        The arm model's own names of the 8 coordinates, order of :data:`COORDINATES` (an
        .osim model's coordinate names; pilotdyn's own: :data:`COORDINATES`).
    source : str
        Where the arm model came from: ``pilotdyn`` (its placement) or a file path.
    """

    model: pin.Model
    constraint: pin.RigidConstraintModel
    pose: ArmPose | None
    segments: ArmSegments | None
    cockpit: Cockpit | None
    body_joints: dict
    body_placements: dict = field(default_factory=dict)
    coordinate_names: tuple = COORDINATES
    source: str = "pilotdyn"

    @property
    def nq(self) -> int:
        return self.model.nq

    def q0(self) -> np.ndarray:
        """Initial configuration: all coordinates zero, shape (8,)."""
        return np.zeros(self.model.nq)

    def new_workspace(self):
        """Fresh (data, constraint data vector, constraint model vector) for computations."""
        data = self.model.createData()
        cmodels = pin.StdVec_RigidConstraintModel()
        cmodels.append(self.constraint)
        cdatas = pin.StdVec_RigidConstraintData()
        cdatas.append(self.constraint.createData())
        pin.initConstraintDynamics(self.model, data, cmodels, cdatas)
        return data, cmodels, cdatas

    def closure_residual(self, q: np.ndarray, data=None, cdata=None) -> np.ndarray:
        """Closure violation of the grasp at ``q``.

        Returns
        -------
        ndarray of shape (6,)
            ``log6(c2Mc1) = -log6(c1Mc2)``: translation (m) then rotation (rad), the sign
            that makes :meth:`closure_jacobian` (Pinocchio's constraint Jacobian) its
            derivative at the manifold.
        """
        if data is None:
            data = self.model.createData()
            cdata = self.constraint.createData()
        pin.forwardKinematics(self.model, data, q)
        self.constraint.calc(self.model, data, cdata)
        return -pin.log6(cdata.c1Mc2).vector

    def closure_jacobian(self, q: np.ndarray, data=None, cdata=None) -> np.ndarray:
        """Jacobian of the closure (6, 8), grip-head frame, consistent with the residual."""
        if data is None:
            data = self.model.createData()
            cdata = self.constraint.createData()
        pin.computeJointJacobians(self.model, data, q)
        self.constraint.calc(self.model, data, cdata)
        return self.constraint.jacobian(self.model, data, cdata)

    def project(self, q: np.ndarray, v: np.ndarray | None = None, data=None, cdata=None,
                tol: float = 1e-13, max_iter: int = 20):
        """Project a configuration (and velocity) onto the closure manifold.

        Minimum-norm Gauss-Newton steps on the 6 closure equations (the 6x8 Jacobian has
        full row rank away from singular poses), then the velocity's component that violates
        ``J v = 0`` is removed (minimum-norm correction).

        Returns
        -------
        q : ndarray of shape (8,)
        v : ndarray of shape (8,) or None
        residual : float
            Largest closure violation left (max of |translation| m and |rotation| rad).
        """
        q, v, r = self.restore(q, v, data, cdata, tol, max_iter)
        return q, v, max(np.sqrt(r[:3] @ r[:3]), np.sqrt(r[3:] @ r[3:]))

    def restore(self, q: np.ndarray, v: np.ndarray | None = None, data=None, cdata=None,
                tol: float = 1e-13, max_iter: int = 20):
        """:meth:`project`, returning the closure residual vector (6,) left at the end.

        Each iterate costs one kinematic pass: ``computeJointJacobians`` gives both the
        residual and the Jacobian, and the Jacobian of the final iterate serves the velocity.
        A step is taken whenever a component exceeds ``tol``.
        """
        if data is None:
            data = self.model.createData()
            cdata = self.constraint.createData()
        model, c = self.model, self.constraint
        q = np.array(q, dtype=float)
        tol2 = tol * tol
        for _ in range(max_iter + 1):
            pin.computeJointJacobians(model, data, q)
            c.calc(model, data, cdata)
            r = -pin.log6(cdata.c1Mc2).vector
            J = c.jacobian(model, data, cdata)
            # max |r_i| <= tol, decided by one dot product when it can be: |r|^2 <= tol^2
            # implies it, |r|^2 > 6 tol^2 excludes it (the simulation's hot path)
            rr = r.dot(r)
            if rr <= tol2 or (rr <= 6.0 * tol2 and np.max(np.abs(r)) <= tol):
                break
            q -= _min_norm(J, r)
        else:
            raise ConfigurationError(f"closure projection did not converge (residual {np.max(np.abs(r)):.2e})")
        if v is not None:
            v = np.asarray(v, dtype=float)
            v = v - _min_norm(J, J @ v)
        return q, v, r

    def restore_step(self, q: np.ndarray, v: np.ndarray, data, cdata, tol: float = 1e-14,
                     fallback: float = 1e-9) -> np.ndarray:
        """Put a state that drifted slightly off the closure back on it, in place.

        The simulation's restore after each output sample (:func:`pilotdyn.simulation.experiment.simulate`):
        the integration error moves the state off the manifold by far less than ``fallback``
        (about 1e-10 per 5 ms step), so one minimum-norm Gauss-Newton step ``dq = -J^+ r``
        leaves a residual of the order of ``|r|^2``, round-off, and needs no check; then the
        velocity is made tangent, ``v -= J^+ J v``, with the Jacobian at the new ``q`` (the one
        before the step would leave ``J v`` of order ``|dq| |v|``, 1e-10, enough for the grasp's
        reaction to do work). Two kinematic passes, the second without the residual. A larger
        residual is handed to :meth:`restore` (Gauss-Newton to ``tol``).

        Parameters
        ----------
        q, v : ndarray of shape (8,)
            Coordinates (rad) and rates (rad/s), modified in place.
        data, cdata : pinocchio.Data, pinocchio.RigidConstraintData
            Workspaces of ``model`` and ``constraint``.
        tol : float
            m and rad, the tolerance of :meth:`restore` on the fallback.
        fallback : float
            m and rad, residual norm (translation and rotation together) above which
            :meth:`restore` is used.

        Returns
        -------
        ndarray of shape (6,)
            The closure residual before the step: translation (m), rotation (rad).
        """
        model, c = self.model, self.constraint
        pin.computeJointJacobians(model, data, q)
        c.calc(model, data, cdata)
        r = -pin.log6(cdata.c1Mc2).vector
        if not r.dot(r) <= fallback * fallback:
            q_new, v_new, _ = self.restore(q, v, data, cdata, tol)
            q[:] = q_new
            v[:] = v_new
            return r
        q -= _min_norm(c.jacobian(model, data, cdata), r)
        pin.computeJointJacobians(model, data, q)
        c.calc(model, data, cdata)
        J = c.jacobian(model, data, cdata)
        v -= _min_norm(J, J @ v)
        return r

    def null_space(self, q: np.ndarray) -> np.ndarray:
        """Orthonormal basis of the closure's tangent space at ``q``, shape (8, 2)."""
        J = self.closure_jacobian(q)
        _, s, vt = np.linalg.svd(J)
        return vt[len(s):].T if len(s) < J.shape[1] else vt[np.sum(s > 1e-10 * s[0]):].T


def _min_norm(J: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Minimum-norm solution of ``J x = b`` for a full-row-rank ``J`` (6 x 8).

    ``J J^T`` is symmetric positive definite: one LAPACK Cholesky solve (``dposv``), a third
    of the cost of ``numpy.linalg.solve`` on this size.
    """
    _, y, info = dposv(J @ J.T, b)
    if info != 0:
        raise ConfigurationError("the closure Jacobian is singular (the arm is at a singular pose)")
    return J.T @ y


def _segment_inertia(segment, rotation: np.ndarray) -> pin.Inertia:
    """Inertia of a segment (long axis x in its own frame) expressed in a joint frame."""
    return pin.Inertia(segment.mass, rotation @ segment.com, rotation @ segment.inertia @ rotation.T)


def build_mechanism(segments: ArmSegments, cockpit: Cockpit, grip_offset: float | None = None,
                    grip_angle: float = GRIP_ANGLE, baumgarte: tuple[float, float] = (0.0, 0.0)) -> Mechanism:
    """Build the Pinocchio model of the arm holding the collective.

    Parameters
    ----------
    segments : ArmSegments
    cockpit : Cockpit
    grip_offset : float, optional
        m, wrist centre to handle point (default: the hand's centre-of-mass distance).
    grip_angle : float
        rad, angle between the hand's long axis and the handle axis (default ``GRIP_ANGLE_DEG``,
        60 deg, the oblique power grip; see :func:`place_arm`).
    baumgarte : (float, float)
        Proportional (1/s^2) and derivative (1/s) gains of the closure's Baumgarte corrector;
        the simulation projects on the manifold anyway, so the default is none.

    Returns
    -------
    Mechanism
    """
    pose = place_arm(segments, cockpit, grip_offset, grip_angle)
    coll = cockpit.collective
    model = pin.Model()
    model.name = "pilot_arm_collective"
    Rs, Re, Rw, Rg, Rc = (pose.shoulder_frame, pose.elbow_frame, pose.wrist_frame,
                          pose.grip_frame, pose.hinge_frame)
    identity = pin.SE3.Identity()
    jsx = model.addJoint(0, pin.JointModelRX(), pin.SE3(Rs, pose.shoulder), "shoulder_x")
    jsy = model.addJoint(jsx, pin.JointModelRY(), identity, "shoulder_y")
    jsz = model.addJoint(jsy, pin.JointModelRZ(), identity, "shoulder_z")
    model.appendBodyToJoint(jsz, _segment_inertia(segments.upper_arm, np.eye(3)), identity)
    je = model.addJoint(jsz, pin.JointModelRZ(), pin.SE3(Rs.T @ Re, Rs.T @ (pose.elbow - pose.shoulder)),
                        "elbow_z")
    model.appendBodyToJoint(je, _segment_inertia(segments.forearm, np.eye(3)), identity)
    jwx = model.addJoint(je, pin.JointModelRX(), pin.SE3(Re.T @ Rw, Re.T @ (pose.wrist - pose.elbow)),
                         "wrist_x")
    jwy = model.addJoint(jwx, pin.JointModelRY(), identity, "wrist_y")
    # hand segment frame (x along the hand) -> wrist frame (z along the hand)
    hand_to_wrist = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    model.appendBodyToJoint(jwy, _segment_inertia(segments.hand, hand_to_wrist), identity)
    jg = model.addJoint(jwy, pin.JointModelRX(), pin.SE3(Rw.T @ Rg, Rw.T @ (pose.handle - pose.wrist)),
                        "grip")
    # grip head: solid cylinder along the handle axis (grip frame x), centred on the handle point
    mh, rh, lh = coll.handle_mass, coll.handle_radius, coll.handle_length
    Ih = np.diag([0.5 * mh * rh**2, mh * (3 * rh**2 + lh**2) / 12, mh * (3 * rh**2 + lh**2) / 12])
    model.appendBodyToJoint(jg, pin.Inertia(mh, np.zeros(3), Ih), identity)
    jc = model.addJoint(0, pin.JointModelRZ(), pin.SE3(Rc, coll.hinge), "collective")
    mb, L = coll.bar_mass, coll.length
    Ib = np.diag([1e-6 * mb, mb * L**2 / 12, mb * L**2 / 12])  # slender rod along hinge-frame x
    model.appendBodyToJoint(jc, pin.Inertia(mb, np.array([L / 2, 0.0, 0.0]), Ib), identity)
    for name, jid in (("upper_arm", jsz), ("forearm", je), ("hand", jwy), ("handle", jg),
                      ("collective_bar", jc)):
        model.addFrame(pin.Frame(name, jid, identity, pin.FrameType.OP_FRAME))
    if tuple(model.names[1:]) != COORDINATES:  # construction invariant, not user input
        raise RuntimeError(f"unexpected joint order {tuple(model.names[1:])}")
    # weld: grip-head frame (on joint 'grip') == handle frame on the collective
    handle_on_collective = pin.SE3(Rc.T @ Rg, Rc.T @ (pose.handle - coll.hinge))
    constraint = pin.RigidConstraintModel(pin.ContactType.CONTACT_6D, model, jg, identity, jc,
                                          handle_on_collective, pin.ReferenceFrame.LOCAL)
    constraint.name = "grasp"
    gains = constraint.m_baumgarte_parameters
    gains.Kp = float(baumgarte[0])
    gains.Kd = float(baumgarte[1])
    constraint.setBaumgarteCorrectorParameters(gains)
    mech = Mechanism(model=model, constraint=constraint, pose=pose, segments=segments,
                     cockpit=cockpit,
                     body_joints={"upper_arm": jsz, "forearm": je, "hand": jwy, "handle": jg,
                                  "collective": jc})
    res = mech.closure_residual(mech.q0())
    if np.max(np.abs(res)) > 1e-12:
        raise ConfigurationError(f"initial configuration violates the closure by {np.max(np.abs(res)):.2e}")
    return mech
