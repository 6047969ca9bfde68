"""The arm-collective mechanism read from an OpenSim arm model (.osim).

An OpenSim user describes the arm with the field's reference tool; this module turns that
model into the same :class:`~pilotdyn.model.mechanism.Mechanism` that pilotdyn builds from its
own placement, so that ``pilotdyn reconstruct``, ``identify`` and ``validate`` take
``--model ARM.osim``. The model is read with OpenSim's own API (PyPI ``opensim``, the
``opensim`` extra), which resolves frames, sockets and the initial assembly exactly as OpenSim
does; bodies, mass properties and joint frames are taken from it.

What the model must hold (``docs/opensim.md``), found by joint name (other names through a
mapping file, :func:`read_mapping`):

* ``shoulder``: a ``CustomJoint`` with three rotational coordinates, parent the seat (ground,
  or a body that only translates: the shaker's prescribed seat), child the upper arm;
* ``elbow``: a ``PinJoint`` or a ``CustomJoint`` with one rotation, upper arm to forearm;
* ``wrist``: a ``CustomJoint`` with two rotations, forearm to hand;
* ``collective``: a ``PinJoint``, seat to the collective;
* the grasp: a ``WeldConstraint`` between the collective and a body (the grip head) carried by
  the hand through a ``PinJoint`` (or one-rotation ``CustomJoint``) about the handle axis; or,
  the other way round, between the hand and a body (the handle) carried by the collective
  through a ``PinJoint`` about the handle axis (read as the first form, exactly: the handle's
  inertia with the hand, a grip head holding :data:`GRIP_HEAD_SHARE` of the collective's).

The laws then act on the model's own coordinates: the shoulder's three in the order of its
``SpatialTransform`` (pilotdyn's slots ``x``, ``y``, ``z``), the elbow's one (``z``), the
wrist's two (``x``, ``y``); each axis is the model's (successive body-fixed rotations, as
OpenSim composes them), and each coordinate is measured from the model's initial pose (its
default values as OpenSim assembles them), so a law's preload ``m0`` is the moment there.
Anything else that would change the arm's dynamics (another joint on an arm body, another
constraint, a coordinate coupled by a non-identity function, a translating arm joint) is one
error naming the element. The Pinocchio model is checked against OpenSim's own kinematics at
random poses before it is returned.

IMU components (``IMU`` on a ``PhysicalOffsetFrame``) give the sensor mountings.
"""

from __future__ import annotations

import hashlib
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from ..errors import ConfigurationError
from .mechanism import COORDINATES, Mechanism
from .sensors import ImuMount

__all__ = ["OsimArm", "load_osim_arm", "read_mapping", "opensim_module", "rotation_matrix", "ARM_JOINTS"]

#: pilotdyn's role of each joint -> the joint name looked for in the model by default
ARM_JOINTS = {"shoulder": "shoulder", "elbow": "elbow", "wrist": "wrist", "collective": "collective"}
_ROTATIONS = {"shoulder": 3, "elbow": 1, "wrist": 2, "grip": 1, "collective": 1}
_ROTATIONAL, _TRANSLATIONAL = 1, 2  # OpenSim Coordinate::MotionType


@dataclass(frozen=True)
class OsimArm:
    """An arm model read from an .osim file.

    Attributes
    ----------
    mechanism : Mechanism
        The Pinocchio mechanism (``pose``, ``segments`` and ``cockpit`` are None); its
        ``coordinate_names`` are the model's coordinate names, order of
        :data:`pilotdyn.model.mechanism.COORDINATES`.
    mounts : tuple of ImuMount
        The IMU components found (channel names ``upper_arm``, ``forearm``), segment = the
        body carrying the frame, offset and rotation in that body's frame.
    gravity : ndarray of shape (3,)
        m/s^2, the model's gravity (ground frame = world).
    initial_values : ndarray of shape (8,)
        rad, the model's coordinates in the initial pose (where pilotdyn's are zero).
    path : str
    sha256 : str
        Of the file's bytes.
    joints : dict of str to str
        pilotdyn role (shoulder, elbow, wrist, grip, collective) -> the model's joint name.
    """

    mechanism: Mechanism
    mounts: tuple
    gravity: np.ndarray
    initial_values: np.ndarray
    path: str
    sha256: str
    joints: dict

    def to_dict(self) -> dict:
        """What RESULT.json records of the model: file, hash, joints and coordinates."""
        from .laws import JOINT_COORDINATES

        law = {}
        for joint, (axes, idx) in JOINT_COORDINATES.items():
            for axis, i in zip(axes, idx):
                law[f"{joint}_{axis}"] = {"model_coordinate": self.mechanism.coordinate_names[i],
                                          "initial_value": float(self.initial_values[i])}
        return {"kind": "osim", "path": self.path, "sha256": self.sha256, "joints": dict(self.joints),
                "law_coordinates": law,
                "grip_coordinate": self.mechanism.coordinate_names[6],
                "collective_coordinate": self.mechanism.coordinate_names[7],
                "gravity": [float(x) for x in self.gravity]}


def read_mapping(path) -> dict:
    """The joint and sensor names of an arm model that does not use pilotdyn's.

    The mapping file is TOML::

        [joints]            # pilotdyn role = the model's joint name
        shoulder = "shoulder_r"
        elbow = "elbow_r"
        wrist = "radiocarpal_r"
        collective = "collective_hinge"
        grip = "grip_pin"   # optional: found from the weld otherwise
        [sensors]           # channel = the model's IMU component name
        upper_arm = "humerus_imu"
        forearm = "radius_imu"

    Parameters
    ----------
    path : str or os.PathLike
        The mapping file.

    Returns
    -------
    dict
        ``{"joints": {...}, "sensors": {...}}`` with the roles given.

    Raises
    ------
    ConfigurationError
        Naming the file and the key at fault.
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigurationError(f"mapping file '{path}': cannot read it ({exc.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigurationError(f"mapping file '{path}' is not valid TOML: {exc}") from None
    allowed = {"joints": set(ARM_JOINTS) | {"grip"}, "sensors": {"upper_arm", "forearm"}}
    out = {"joints": {}, "sensors": {}}
    for table, values in doc.items():
        if table not in allowed or not isinstance(values, dict):
            raise ConfigurationError(f"mapping file '{path}': unknown table {table!r} (joints, sensors)")
        for key, value in values.items():
            if key not in allowed[table]:
                raise ConfigurationError(f"mapping file '{path}': unknown key {table}.{key} "
                                         f"(one of {', '.join(sorted(allowed[table]))})")
            if not isinstance(value, str) or not value:
                raise ConfigurationError(f"mapping file '{path}': {table}.{key} must be a name")
            out[table][key] = value
    return out


def opensim_module():
    """OpenSim's Python package, its log limited to errors; a clear error when it is missing."""
    try:
        import opensim
    except ImportError:
        raise ConfigurationError("reading an .osim arm model needs OpenSim's Python package "
                                 "(pip install 'pilotdyn[opensim]')") from None
    opensim.Logger.setLevelString("error")
    return opensim


def rotation_matrix(transform) -> np.ndarray:
    """The rotation of a SimTK ``Transform`` (OpenSim's frame placements).

    Parameters
    ----------
    transform : opensim.Transform
        E.g. ``frame.getTransformInGround(state)``: the frame's placement in ground.

    Returns
    -------
    ndarray of shape (3, 3)
        ``transform.R()`` (its columns the frame's axes in the parent frame).
    """
    R = transform.R()
    return np.array([[R.get(i, k) for k in range(3)] for i in range(3)])


def _se3(transform) -> pin.SE3:
    p = np.array([transform.p().get(i) for i in range(3)])
    return pin.SE3(rotation_matrix(transform), p)


def _vec(v) -> np.ndarray:
    return np.array([v.get(i) for i in range(3)])


def _rot(axis: np.ndarray, angle: float) -> pin.SE3:
    return pin.SE3(Rotation.from_rotvec(axis * angle).as_matrix(), np.zeros(3))


class _Reader:
    def __init__(self, osim, model, state, path: str):
        self.osim, self.model, self.state, self.path = osim, model, state, path

    def fail(self, what: str):
        raise ConfigurationError(f"{self.path}: {what}")

    def joint(self, name: str, role: str):
        joints = self.model.getJointSet()
        if not joints.contains(name):
            self.fail(f"no joint named {name!r} (pilotdyn's {role}); the model's joints are "
                      f"{', '.join(joints.get(i).getName() for i in range(joints.getSize()))} "
                      "(other names: a mapping file, --model-map)")
        return joints.get(name)

    def base(self, frame) -> str:
        return frame.findBaseFrame().getName()

    def motion(self, joint, role: str):
        """The joint's motion as a sequence: ('fixed', SE3) and ('rot', axis, coordinate)."""
        kind = joint.getConcreteClassName()
        name = joint.getName()
        steps = []
        if kind == "PinJoint":
            steps.append(("rot", np.array([0.0, 0.0, 1.0]), joint.get_coordinates(0).getName()))
        elif kind == "CustomJoint":
            st = self.osim.CustomJoint.safeDownCast(joint).getSpatialTransform()
            offset = np.zeros(3)
            for i in range(3, 6):  # translations act in the parent frame, before the rotations
                ta = st.getTransformAxis(i)
                fn = ta.get_function()
                if ta.getCoordinateNamesInArray().getSize() > 0 or fn.getConcreteClassName() != "Constant":
                    self.fail(f"joint {name!r} ({role}): {ta.getName()} moves with a coordinate; "
                              "the arm's joints only rotate")
                offset += self.osim.Constant.safeDownCast(fn).getValue() * _unit(_vec(ta.getAxis()))
            steps.append(("fixed", pin.SE3(np.eye(3), offset)))
            for i in range(3):
                ta = st.getTransformAxis(i)
                axis = _unit(_vec(ta.getAxis()))
                fn = ta.get_function()
                names = ta.getCoordinateNamesInArray()
                cls = fn.getConcreteClassName()
                if names.getSize() == 0:
                    if cls != "Constant":
                        self.fail(f"joint {name!r} ({role}): {ta.getName()} has a {cls} of no coordinate")
                    steps.append(("fixed", _rot(axis, self.osim.Constant.safeDownCast(fn).getValue())))
                    continue
                if names.getSize() != 1 or cls != "LinearFunction":
                    self.fail(f"joint {name!r} ({role}): {ta.getName()} is a {cls} of "
                              f"{names.getSize()} coordinates; pilotdyn takes one coordinate, "
                              "LinearFunction 1 0")
                lf = self.osim.LinearFunction.safeDownCast(fn)
                if abs(lf.getSlope() - 1.0) > 1e-12 or abs(lf.getIntercept()) > 1e-12:
                    self.fail(f"joint {name!r} ({role}): {ta.getName()} scales or offsets its coordinate "
                              f"(LinearFunction {lf.getSlope():g} {lf.getIntercept():g}); pilotdyn takes 1 0")
                steps.append(("rot", axis, names.get(0)))
        else:
            self.fail(f"joint {name!r} ({role}) is a {kind}; pilotdyn reads a PinJoint or a CustomJoint there")
        coords = [s[2] for s in steps if s[0] == "rot"]
        if len(coords) != _ROTATIONS[role] or len(set(coords)) != len(coords):
            self.fail(f"joint {name!r} ({role}) has {len(set(coords))} rotational coordinates, "
                      f"pilotdyn's {role} has {_ROTATIONS[role]}")
        for c in coords:
            co = self.model.getCoordinateSet().get(c)
            if co.getMotionType() != _ROTATIONAL:
                self.fail(f"coordinate {c!r} of joint {name!r} is not rotational")
            if co.get_locked() or co.get_prescribed():
                self.fail(f"coordinate {c!r} of joint {name!r} is locked or prescribed; the arm's coordinates "
                          "must be free")
        return steps, coords

    def offsets(self, joint):
        """(parent body name, X_parentbody_Jp, child body name, X_childbody_Jc)."""
        pf, cf = joint.getParentFrame(), joint.getChildFrame()
        return (self.base(pf), _se3(pf.findTransformInBaseFrame()),
                self.base(cf), _se3(cf.findTransformInBaseFrame()))


def _revolute(axis: np.ndarray):
    """Pinocchio joint and frame change for a rotation about ``axis`` (unit, parent frame).

    Returns ``(joint model, SE3)``: ``RX``/``RY``/``RZ`` with the identity when the axis is a
    frame axis (exact), else ``RZ`` with a rotation whose third column is the axis.
    """
    for i, kind in enumerate((pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ)):
        e = np.zeros(3)
        e[i] = 1.0
        if np.array_equal(axis, e):
            return kind(), pin.SE3.Identity()
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    x = np.cross(helper, axis)
    x /= np.linalg.norm(x)
    return pin.JointModelRZ(), pin.SE3(np.column_stack([x, np.cross(axis, x), axis]), np.zeros(3))


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    if n < 1e-12:
        raise ConfigurationError("a joint axis has zero length")
    return v / n


def _inertia(body) -> pin.Inertia:
    """Spatial inertia in the body frame: OpenSim's inertia is about the mass centre."""
    inertia = body.getInertia()
    m, p = inertia.getMoments(), inertia.getProducts()
    Ic = np.array([[m.get(0), p.get(0), p.get(1)], [p.get(0), m.get(1), p.get(2)], [p.get(1), p.get(2), m.get(2)]])
    return pin.Inertia(body.getMass(), _vec(body.getMassCenter()), Ic)


def load_osim_arm(path, mapping: dict | None = None, check_poses: int = 5) -> OsimArm:
    """Read an OpenSim arm model into pilotdyn's mechanism.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.osim`` file (layout: module docstring, ``docs/opensim.md``).
    mapping : dict, optional
        From :func:`read_mapping`: the model's names of pilotdyn's joints and sensors.
    check_poses : int
        Random poses (coordinates within 0.3 rad of the initial pose) at which every arm
        body's placement by Pinocchio is compared with OpenSim's (to 1e-9 m and rad).

    Returns
    -------
    OsimArm

    Raises
    ------
    ConfigurationError
        One sentence naming the file and the element the mechanism cannot represent.
    """
    osim = opensim_module()
    path = Path(path)
    model, state, digest = _open_model(osim, path)
    r = _Reader(osim, model, state, str(path))
    mapping = mapping or {}
    names = {**ARM_JOINTS, **mapping.get("joints", {})}
    joints = {role: r.joint(names[role], role) for role in ARM_JOINTS}
    grasp = _find_grasp(r, joints)
    joints["grip"] = _grip_joint(r, mapping.get("joints", {}).get("grip"), grasp.handle)
    bodies = _check_topology(r, joints, grasp)
    X_seat = _seat_placement(r, bodies.seat)
    tree, grip_side, collective_side, coordinate_names = _build_tree(r, joints, grasp, bodies, X_seat, path.stem)
    mech = _mechanism(tree, grip_side, collective_side, bodies, coordinate_names, str(path))
    res = mech.closure_residual(mech.q0())
    if np.max(np.abs(res)) > 1e-9:
        r.fail(f"the WeldConstraint {grasp.weld.getName()!r} is violated by {np.max(np.abs(res)):.2e} in the "
               "initial pose")
    q_init = np.array([tree.initial[c] for c in coordinate_names])
    # (b)'s handle hangs on the collective in OpenSim and on the hand here: the same only on the
    # closure, so it is left out of the open-chain comparison (the closure check above holds it)
    checked = bodies.moving - ({bodies.handle} if grasp.welded_to_hand else set())
    _check_kinematics(r, mech, coordinate_names, q_init, {b: tree.body_joint[b] for b in checked},
                      tree.body_frame, X_seat, check_poses)
    mounts = _imu_mounts(r, mapping.get("sensors", {}), {bodies.upper_arm: "upper_arm", bodies.forearm: "forearm"},
                         bodies.moving)
    gravity = _vec(model.getGravity())
    joint_names = {role: j.getName() for role, j in joints.items()}
    return OsimArm(mechanism=mech, mounts=mounts, gravity=gravity, initial_values=q_init, path=str(path),
                   sha256=digest, joints=joint_names)


def _open_model(osim, path: Path):
    """OpenSim's model of the file, its initial (assembled) state, and the file's SHA-256."""
    if not path.is_file():
        raise ConfigurationError(f"{path}: no such file")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    try:
        model = osim.Model(str(path))
        state = model.initSystem()
    except Exception as exc:  # OpenSim raises its own exception types (RuntimeError subclasses)
        text = str(exc).strip().splitlines()
        raise ConfigurationError(f"{path}: OpenSim cannot load the model ({text[0] if text else type(exc).__name__})") from None
    return model, state, digest


@dataclass(frozen=True)
class _ArmBodies:
    """The model's names of the bodies pilotdyn's mechanism has (``seat``: ground or the
    shaker's translating body; ``handle``: the body on the grip's joint, welded)."""

    seat: str
    upper_arm: str
    forearm: str
    hand: str
    handle: str
    collective: str

    @property
    def moving(self) -> set:
        """The five bodies the arm's joints carry."""
        return {self.upper_arm, self.forearm, self.hand, self.handle, self.collective}


@dataclass(frozen=True)
class _Grasp:
    """The enforced WeldConstraint and which way round it holds the arm: (a) the grip head
    welded to the collective (``frames``: its frames on the head and on the collective), or
    (b) the hand welded to a handle on the collective (``welded_to_hand``). ``handle`` is
    the body on the grip's joint (the grip head, or the handle); the names are the model's."""

    weld: object
    welded_to_hand: bool
    hand: str
    handle: str
    collective: str
    frames: tuple | None


def _find_grasp(r, joints: dict) -> _Grasp:
    """The one enforced WeldConstraint, between the collective and a body on a pin carried by
    the hand (a), or between the hand and a body carried by the collective (b)."""
    osim, model, state = r.osim, r.model, r.state
    cons = model.getConstraintSet()
    welds = []
    for i in range(cons.getSize()):
        c = cons.get(i)
        if not c.isEnforced(state):
            continue
        if c.getConcreteClassName() != "WeldConstraint":
            r.fail(f"constraint {c.getName()!r} is a {c.getConcreteClassName()}; pilotdyn's arm has only "
                   "the grasp, a WeldConstraint")
        welds.append(osim.WeldConstraint.safeDownCast(c))
    if len(welds) != 1:
        r.fail(f"{len(welds)} enforced WeldConstraints; pilotdyn needs exactly one, the grasp "
               "(grip head welded to the collective)")
    weld = welds[0]
    f1 = osim.PhysicalFrame.safeDownCast(weld.getConnectee("frame1"))
    f2 = osim.PhysicalFrame.safeDownCast(weld.getConnectee("frame2"))
    coll_body = r.offsets(joints["collective"])[2]
    hand = r.offsets(joints["wrist"])[2]
    b1, b2 = r.base(f1), r.base(f2)
    # the grasp, either way round: (a) a grip head on a pin on the hand, welded to the collective
    # (pilotdyn's own tree and export); (b) a handle on a pin on the collective, the hand welded
    # to it -- read as (a): the handle's inertia rides with the hand it is welded to, and the
    # grip head on the hand's pin takes a share of the collective's (exact: welded to it)
    if coll_body in (b1, b2):
        head, head_frame, coll_frame = (b2, f2, f1) if b1 == coll_body else (b1, f1, f2)
        welded_to_hand, frames = False, (head_frame, coll_frame)
    elif hand in (b1, b2):
        head = b2 if b1 == hand else b1
        welded_to_hand, frames = True, None
    else:
        r.fail(f"the WeldConstraint {weld.getName()!r} joins {b1!r} and {b2!r}: pilotdyn's grasp welds the "
               f"collective ({coll_body!r}) or the hand ({hand!r}) to the body on the grip's PinJoint")
    return _Grasp(weld=weld, welded_to_hand=welded_to_hand, hand=hand, handle=head, collective=coll_body,
                  frames=frames)


def _carriers(r) -> dict:
    """Body name -> the joints whose child it is."""
    jointset = r.model.getJointSet()
    child_of = {}
    for i in range(jointset.getSize()):
        j = jointset.get(i)
        child_of.setdefault(r.base(j.getChildFrame()), []).append(j)
    return child_of


def _grip_joint(r, name: str | None, head: str):
    """The grip's joint: the mapping's ``name``, else the one joint carrying the welded body."""
    if name is not None:
        return r.joint(name, "grip")
    carriers = _carriers(r).get(head, [])
    if len(carriers) != 1:
        r.fail(f"the welded body {head!r} is not carried by exactly one joint")
    return carriers[0]


def _check_topology(r, joints: dict, grasp: _Grasp) -> _ArmBodies:
    """The arm's bodies, once the joints chain them as pilotdyn's mechanism does (shoulder and
    collective on the seat, elbow, wrist, grip in turn) and no other joint moves one."""
    hand, head, coll_body = grasp.hand, grasp.handle, grasp.collective
    coll_parent = r.offsets(joints["collective"])[0]
    s_parent, _, upper, _ = r.offsets(joints["shoulder"])
    e_parent, _, fore, _ = r.offsets(joints["elbow"])
    w_parent, _, _, _ = r.offsets(joints["wrist"])
    g_parent, _, g_child, _ = r.offsets(joints["grip"])
    for role, parent, expected in (("elbow", e_parent, upper), ("wrist", w_parent, fore),
                                   ("grip", g_parent, coll_body if grasp.welded_to_hand else hand)):
        if parent != expected:
            r.fail(f"joint {joints[role].getName()!r} ({role}) hangs on {parent!r}, not on {expected!r}")
    if g_child != head:
        r.fail(f"joint {joints['grip'].getName()!r} (grip) carries {g_child!r}, but the weld holds {head!r}")
    if s_parent != coll_parent:
        r.fail(f"the shoulder hangs on {s_parent!r} and the collective on {coll_parent!r}: both must "
               "hang on the seat")
    bodies = _ArmBodies(seat=s_parent, upper_arm=upper, forearm=fore, hand=hand, handle=head, collective=coll_body)
    if len(bodies.moving) != 5 or bodies.seat in bodies.moving:
        r.fail("the shoulder, elbow, wrist, grip and collective joints must carry five different bodies")
    used = {j.getName() for j in joints.values()}
    jointset = r.model.getJointSet()
    for i in range(jointset.getSize()):
        j = jointset.get(i)
        if j.getName() in used:
            continue
        if r.base(j.getParentFrame()) in bodies.moving or r.base(j.getChildFrame()) in bodies.moving:
            r.fail(f"joint {j.getName()!r} ({j.getConcreteClassName()}) moves an arm body; pilotdyn's "
                   "mechanism has only the shoulder, elbow, wrist, grip and collective")
    return bodies


def _seat_placement(r, seat: str) -> pin.SE3:
    """The seat's placement in ground in the initial pose: ground, or a body whose joints only
    translate (the shaker) and whose axes are the world's."""
    if seat == "ground":
        return pin.SE3.Identity()
    X_seat = _se3(r.model.getBodySet().get(seat).getTransformInGround(r.state))
    child_of = _carriers(r)
    body = seat
    while body != "ground":
        carriers = child_of.get(body, [])
        if len(carriers) != 1:
            r.fail(f"the seat body {body!r} is not carried by exactly one joint")
        j = carriers[0]
        for k in range(j.numCoordinates()):
            if j.get_coordinates(k).getMotionType() != _TRANSLATIONAL:
                r.fail(f"joint {j.getName()!r} rotates the seat; pilotdyn's seat only translates")
        body = r.base(j.getParentFrame())
    if np.max(np.abs(X_seat.rotation - np.eye(3))) > 1e-9:
        r.fail(f"the seat body {seat!r} is turned against ground; its axes must be the world's")
    return X_seat


class _TreeBuilder:
    """Pinocchio's tree of the arm, one model joint at a time (ground is the base: the seat's
    placement at the initial time).

    Attributes
    ----------
    model : pinocchio.Model
    initial : dict of str to float
        rad, each coordinate's value in the model's initial pose.
    body_joint, body_frame : dict
        Per model body, its Pinocchio joint and its frame in that joint's frame.
    """

    def __init__(self, r, joints: dict, name: str):
        self.r, self.joints = r, joints
        self.model = pin.Model()
        self.model.name = name
        self.initial, self.body_joint, self.body_frame = {}, {}, {}

    def add(self, role: str, parent_jid: int, parent_placement: pin.SE3):
        """Add the joint of ``role`` and its child body; its last Pinocchio joint and its
        coordinates' names."""
        _, X_P_Jp, child, X_C_Jc = self.r.offsets(self.joints[role])
        steps, coords = self.r.motion(self.joints[role], role)
        coord_set = self.r.model.getCoordinateSet()
        placement = parent_placement * X_P_Jp
        jid = parent_jid
        for step in steps:
            if step[0] == "fixed":
                placement = placement * step[1]
                continue
            _, axis, cname = step
            q0 = coord_set.get(cname).getValue(self.r.state)
            self.initial[cname] = q0
            # a turn about the model's axis a is R_a Rz(q) R_a^T, R_a's third column a: the
            # joint frame carries a on its z (pilotdyn's batch kinematics take RX, RY, RZ joints)
            kind, to_axis = _revolute(axis)
            placement = placement * _rot(axis, q0) * to_axis
            jid = self.model.addJoint(jid, kind, placement, COORDINATES[self.model.njoints - 1])
            placement = to_axis.inverse()
        # the child body: its frame in the last joint's frame
        X_J_C = placement * X_C_Jc.inverse()
        self.model.appendBodyToJoint(jid, _inertia(self.r.model.getBodySet().get(child)).se3Action(X_J_C),
                                     pin.SE3.Identity())
        self.body_joint[child], self.body_frame[child] = jid, X_J_C
        return jid, coords


def _build_tree(r, joints: dict, grasp: _Grasp, bodies: _ArmBodies, X_seat: pin.SE3, name: str):
    """The tree joint by joint; the builder, the grasp's two sides ``(joint id, placement)``
    and the coordinates' names in pilotdyn's order."""
    tree = _TreeBuilder(r, joints, name)
    hand, head, coll_body = bodies.hand, bodies.handle, bodies.collective
    js, cs = tree.add("shoulder", 0, X_seat)
    je, ce = tree.add("elbow", js, tree.body_frame[bodies.upper_arm])
    jw, cw = tree.add("wrist", je, tree.body_frame[bodies.forearm])
    if not grasp.welded_to_hand:
        jg, cg = tree.add("grip", jw, tree.body_frame[hand])
        jc, cc = tree.add("collective", 0, X_seat)
        head_frame, coll_frame = grasp.frames
        weld1 = tree.body_frame[head] * _se3(head_frame.findTransformInBaseFrame())
        weld2 = tree.body_frame[coll_body] * _se3(coll_frame.findTransformInBaseFrame())
    else:
        jg, cg, jc, cc, weld1, weld2 = _grip_on_collective(r, tree, joints["grip"], jw, hand, head, coll_body,
                                                           X_seat)
    if tuple(tree.model.names[1:]) != COORDINATES:
        raise RuntimeError(f"unexpected joint order {tuple(tree.model.names[1:])}")
    return tree, (jg, weld1), (jc, weld2), tuple(cs + ce + cw + cg + cc)


def _mechanism(tree: _TreeBuilder, grip_side, collective_side, bodies: _ArmBodies, coordinate_names,
               source: str) -> Mechanism:
    """The Mechanism of the tree: the grasp's 6D constraint, frames named by pilotdyn's
    bodies (and by the model's)."""
    model_pin = tree.model
    constraint = pin.RigidConstraintModel(pin.ContactType.CONTACT_6D, model_pin, grip_side[0], grip_side[1],
                                          collective_side[0], collective_side[1], pin.ReferenceFrame.LOCAL)
    constraint.name = "grasp"
    aliases = {"upper_arm": bodies.upper_arm, "forearm": bodies.forearm, "hand": bodies.hand,
               "handle": bodies.handle, "collective": bodies.collective}
    body_joints = {alias: tree.body_joint[b] for alias, b in aliases.items()}
    body_placements = {alias: tree.body_frame[b] for alias, b in aliases.items()}
    for b in bodies.moving:
        body_joints.setdefault(b, tree.body_joint[b])
        body_placements.setdefault(b, tree.body_frame[b])
    for alias, jid in body_joints.items():
        if not model_pin.existFrame(alias):
            model_pin.addFrame(pin.Frame(alias, jid, body_placements[alias], pin.FrameType.OP_FRAME))
    return Mechanism(model=model_pin, constraint=constraint, pose=None, segments=None, cockpit=None,
                     body_joints=body_joints, body_placements=body_placements,
                     coordinate_names=coordinate_names, source=source)


#: share of the collective's inertia given to the grip head when the model welds the hand to a
#: handle on the collective (any share is exact: the grip head is welded to the collective)
GRIP_HEAD_SHARE = 0.5


def _grip_on_collective(r, tree, grip, jw, hand, head, coll_body, base_placement):
    """Grasp (b): the model's PinJoint carries the handle on the collective, the hand is welded to
    it. Built as pilotdyn's tree: the handle's inertia on the hand (its pose there from the
    assembled initial pose), a grip joint on the hand about the same axis carrying a grip head
    with a share of the collective's inertia, welded to the collective at the pin's frame."""
    model, state = r.model, r.state
    model_pin, body_frame, body_joint = tree.model, tree.body_frame, tree.body_joint
    if grip.getConcreteClassName() != "PinJoint":
        r.fail(f"joint {grip.getName()!r} (grip) carries the handle on the collective as a "
               f"{grip.getConcreteClassName()}; pilotdyn reads a PinJoint there")
    r.motion(grip, "grip")  # its coordinate: one, rotational, free
    bodies = model.getBodySet()
    X_G_hand = _se3(bodies.get(hand).getTransformInGround(state))
    X_G_head = _se3(bodies.get(head).getTransformInGround(state))
    X_hand_head = X_G_hand.inverse() * X_G_head
    # the handle rides with the hand
    model_pin.appendBodyToJoint(jw, _inertia(bodies.get(head)).se3Action(body_frame[hand] * X_hand_head),
                                pin.SE3.Identity())
    body_joint[head], body_frame[head] = jw, body_frame[hand] * X_hand_head
    _, X_C_Jp, _, X_H_Jc = r.offsets(grip)
    cname = grip.get_coordinates(0).getName()
    q0 = grip.get_coordinates(0).getValue(state)
    tree.initial[cname] = q0
    # the pin turns Jc against Jp by q about z: the grip joint turns Jp against Jc by -q
    placement = body_frame[head] * X_H_Jc * _rot(np.array([0.0, 0.0, 1.0]), -q0)
    jg = model_pin.addJoint(jw, pin.JointModelRZ(), placement, COORDINATES[model_pin.njoints - 1])
    coll_inertia = _inertia(bodies.get(coll_body))
    share = pin.Inertia(GRIP_HEAD_SHARE * coll_inertia.mass, coll_inertia.lever,
                        GRIP_HEAD_SHARE * coll_inertia.inertia)
    model_pin.appendBodyToJoint(jg, share.se3Action(X_C_Jp.inverse()), pin.SE3.Identity())
    jc, cc = tree.add("collective", 0, base_placement)
    rest = pin.Inertia((1 - GRIP_HEAD_SHARE) * coll_inertia.mass, coll_inertia.lever,
                       (1 - GRIP_HEAD_SHARE) * coll_inertia.inertia)
    model_pin.inertias[jc] = rest.se3Action(body_frame[coll_body])
    return jg, [cname], jc, cc, pin.SE3.Identity(), body_frame[coll_body] * X_C_Jp


def _check_kinematics(r, mech, coordinate_names, q_init, body_joint, body_frame, X_seat, poses):
    """Compare each arm body's placement (Pinocchio) with OpenSim's at random poses."""
    model, state = r.model, r.state
    coords = model.getCoordinateSet()
    data = mech.model.createData()
    rng = np.random.default_rng(0)
    for k in range(poses + 1):
        dq = np.zeros(8) if k == 0 else rng.uniform(-0.3, 0.3, 8)
        s = model.initializeState() if k else state
        for name, value in zip(coordinate_names, q_init + dq):
            coords.get(name).setValue(s, float(value), False)
        model.realizePosition(s)
        pin.forwardKinematics(mech.model, data, dq)
        for body, jid in body_joint.items():
            ref = _se3(model.getBodySet().get(body).getTransformInGround(s))
            mine = data.oMi[jid] * body_frame[body]
            err = pin.log6(ref.inverse() * mine).vector
            if np.max(np.abs(err)) > 1e-9:
                r.fail(f"pilotdyn cannot reproduce OpenSim's placement of body {body!r} "
                       f"(off by {np.max(np.abs(err)):.1e} at a test pose): an element of its joints "
                       "is not one pilotdyn represents")


def _imu_mounts(r, sensor_names: dict, channel_of_body: dict, arm_bodies: set) -> tuple:
    """IMU components on PhysicalOffsetFrames: channel name, body, offset, rotation."""
    osim = r.osim
    found = {}
    for comp in r.model.getComponentsList():
        if comp.getConcreteClassName() != "IMU":
            continue
        imu = osim.IMU.safeDownCast(comp)
        frame = osim.PhysicalFrame.safeDownCast(imu.getConnectee("frame"))
        body = frame.findBaseFrame().getName()
        name = imu.getName()
        channel = next((ch for ch, n in sensor_names.items() if n == name), None)
        if channel is None:
            stem = name[:-4] if name.endswith("_imu") else name
            channel = stem if stem in ("upper_arm", "forearm") else channel_of_body.get(body)
        if channel is None or channel in found:
            continue
        if body not in arm_bodies:
            r.fail(f"IMU {name!r} sits on {body!r}, not on an arm body")
        X = _se3(frame.findTransformInBaseFrame())
        found[channel] = ImuMount(channel, body, X.translation, Rotation.from_matrix(X.rotation).as_rotvec())
    return tuple(found[c] for c in ("upper_arm", "forearm") if c in found)

