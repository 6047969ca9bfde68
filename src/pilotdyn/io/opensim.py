"""OpenSim 4 models (.osim), written with the standard library (xml.etree), and OpenSim's
simulation of them.

Two models: the whole pilot (:func:`osim_tree`, :func:`write_osim`; ``pilotdyn model --osim``,
below), and the arm-collective mechanism with its law, grasp, sensors and an experiment's seat
motion (:func:`arm_osim_tree`, :func:`write_arm_osim`; ``pilotdyn export-osim``,
``docs/opensim.md``), which :func:`simulate_arm_osim` integrates with OpenSim's ``Manager`` and
reads back as pilotdyn's channels.

The whole pilot's model keeps pilotdyn's frames (``docs/pilot.md``): ground is the seat frame, X forward,
Y left, **Z up**, gravity ``(0, 0, -9.80665)`` (OpenSim's viewer shows Y up, so the pilot
appears lying down; the numbers are pilotdyn's). Bodies: the 17 segments with their mass,
centre of mass and inertia (body frame = pilotdyn's body frame, origin at the proximal joint
centre). Joints: one ``CustomJoint`` per joint of Table 2 with the coordinates of
:data:`pilotdyn.model.pilot.JOINTS`, rotations about Y, X, Z (spherical) or Y (revolute) in that
order, ranges the anatomical ranges; the root ``pelvis_root`` joins the lower torso to ground
with three translations and three rotations. Every coordinate's ``default_value`` is the
placed pose, so the model opens seated in the cockpit.

OpenSim itself (PyPI ``opensim``) is not needed to write either file; the test suite uses it
to load them, and :func:`simulate_arm_osim` needs it.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..model.mechanism import STANDARD_GRAVITY
from ..model.pilot import JOINT_RANGES_DEG, JOINTS, body_origin

__all__ = ["write_osim", "osim_tree", "arm_osim_tree", "write_arm_osim", "simulate_arm_osim",
           "prescribed_seat_motion"]

_AXES = {"x": "1 0 0", "y": "0 1 0", "z": "0 0 1"}


def _v(x) -> str:
    return " ".join(f"{float(c):.17g}" for c in np.ravel(x))


def _sub(parent, tag, text=None, **attrib):
    e = ET.SubElement(parent, tag, attrib)
    if text is not None:
        e.text = text
    return e


def _model_element(doc, name: str, credits: str, gravity: str):
    """The ``Model`` element of ``doc`` with its header: credits, SI units, gravity, ground."""
    model = _sub(doc, "Model", name=name)
    _sub(model, "credits", credits)
    _sub(model, "length_units", "meters")
    _sub(model, "force_units", "N")
    _sub(model, "gravity", gravity)
    _sub(model, "Ground", name="ground")
    return model


def _body(bodies, name: str, mass: float, com, inertia):
    """A ``Body``: mass (kg), mass centre (m, body frame), inertia (3, 3) about the mass centre."""
    b = _sub(bodies, "Body", name=name)
    _sub(b, "mass", f"{mass:.17g}")
    _sub(b, "mass_center", _v(com))
    I = inertia
    _sub(b, "inertia", _v([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]))
    return b


def _custom_joint(joints, name, parent_path, child_path, offset, coords, rotations, translations=()):
    """CustomJoint: coordinates = [(name, default, (lo, hi) or None, kind)] in order."""
    j = _sub(joints, "CustomJoint", name=name)
    _sub(j, "socket_parent_frame", f"{name}_parent_offset")
    _sub(j, "socket_child_frame", f"{name}_child_offset")
    cs = _sub(j, "coordinates")
    for cname, default, rng, kind in coords:
        c = _sub(cs, "Coordinate", name=cname)
        _sub(c, "motion_type", kind)
        _sub(c, "default_value", f"{default:.17g}")
        _sub(c, "default_speed_value", "0")
        if rng is None:
            _sub(c, "range", "-100 100" if kind == "translational" else "-6.2831853 6.2831853")
            _sub(c, "clamped", "false")
        else:
            _sub(c, "range", _v(np.deg2rad(rng)))
            _sub(c, "clamped", "true")
        _sub(c, "locked", "false")
    frames = _sub(j, "frames")
    for suffix, path, trans in (("parent_offset", parent_path, offset), ("child_offset", child_path, np.zeros(3))):
        f = _sub(frames, "PhysicalOffsetFrame", name=f"{name}_{suffix}")
        _sub(f, "socket_parent", path)
        _sub(f, "translation", _v(trans))
        _sub(f, "orientation", "0 0 0")
    st = _sub(j, "SpatialTransform")
    rot = list(rotations) + [None] * (3 - len(rotations))
    used = [axis for _, axis in rotations]
    spare = [a for a in ("x", "y", "z") if a not in used]
    for i, item in enumerate(rot):
        ta = _sub(st, "TransformAxis", name=f"rotation{i + 1}")
        if item is None:
            _sub(ta, "coordinates", "")
            _sub(ta, "axis", _AXES[spare.pop(0)])
            fn = _sub(ta, "function")
            _sub(_sub(fn, "Constant"), "value", "0")
        else:
            cname, axis = item
            _sub(ta, "coordinates", cname)
            _sub(ta, "axis", _AXES[axis])
            fn = _sub(ta, "function")
            _sub(_sub(fn, "LinearFunction"), "coefficients", "1 0")
    tr = list(translations) + [None] * (3 - len(translations))
    for i, item in enumerate(tr):
        ta = _sub(st, "TransformAxis", name=f"translation{i + 1}")
        axis = "xyz"[i]
        _sub(ta, "coordinates", "" if item is None else item)
        _sub(ta, "axis", _AXES[axis])
        fn = _sub(ta, "function")
        if item is None:
            _sub(_sub(fn, "Constant"), "value", "0")
        else:
            _sub(_sub(fn, "LinearFunction"), "coefficients", "1 0")
    return j


def osim_tree(pilot, q=None, name: str = "pilotdyn_pilot") -> ET.ElementTree:
    """The OpenSim document of a pilot model, posed at ``q`` (default: standing).

    Parameters
    ----------
    pilot : pilotdyn.model.pilot.PilotModel
    q : ndarray of shape (46,), optional
        Coordinates in the order of ``pilot.coordinates`` (root translations m, angles
        rad), e.g. :attr:`pilotdyn.model.placement.Placement.q`; default ``pilot.neutral()``.
    name : str
        The ``name`` attribute of the OpenSim ``Model`` element.

    Returns
    -------
    xml.etree.ElementTree.ElementTree
        The indented ``OpenSimDocument`` (version 40000), SI units, ground = seat frame
        (X forward, Y left, Z up).
    """
    q = pilot.neutral() if q is None else np.asarray(q, dtype=float)
    value = dict(zip(pilot.coordinates, q))
    subject = pilot.subject
    doc = ET.Element("OpenSimDocument", Version="40000")
    model = _model_element(doc, name, f"pilotdyn: {subject.sex}, {subject.height:.3f} m, {subject.body_mass:.1f} kg; "
                                      "segments from de Leva (1996), Table 4", f"0 0 {-STANDARD_GRAVITY!r}")
    bodies = _sub(_sub(model, "BodySet", name="bodyset"), "objects")
    for body, seg in subject.segments.items():
        _body(bodies, body, seg.mass, seg.com, seg.inertia)
    joints = _sub(_sub(model, "JointSet", name="jointset"), "objects")
    root = [(c, value[c], None, "translational" if c.startswith("root_t") else "rotational")
            for c in pilot.coordinates[:6]]
    # pinocchio's root: translation, then Y, X, Z rotations; OpenSim applies the rotations
    # first about axes fixed in the rotating frame, then the translations in the parent frame
    _custom_joint(joints, "pelvis_root", "/ground", "/bodyset/lower_torso", np.zeros(3), root,
                  [("root_y", "y"), ("root_x", "x"), ("root_z", "z")], ("root_tx", "root_ty", "root_tz"))
    for jname, parent, child, kind in JOINTS:
        axes = ("y", "x", "z") if kind == "spherical" else ("y",)
        coords = [(f"{jname}_{a}", value[f"{jname}_{a}"], JOINT_RANGES_DEG[f"{jname}_{a}"], "rotational")
                  for a in axes]
        _custom_joint(joints, jname, f"/bodyset/{parent}", f"/bodyset/{child}",
                      body_origin(subject, child) - body_origin(subject, parent), coords,
                      [(f"{jname}_{a}", a) for a in axes])
    ET.indent(doc)
    return ET.ElementTree(doc)


def write_osim(path, pilot, q=None, name: str = "pilotdyn_pilot") -> Path:
    """Write the OpenSim 4 model of ``pilot`` posed at ``q`` to ``path`` (.osim).

    Parameters
    ----------
    path : str or os.PathLike
        The ``.osim`` file to write (UTF-8 XML).
    pilot : pilotdyn.model.pilot.PilotModel
    q : ndarray of shape (46,), optional
        Coordinates, as in :func:`osim_tree`; default ``pilot.neutral()`` (standing).
    name : str
        The ``name`` attribute of the OpenSim ``Model`` element.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    path = Path(path)
    osim_tree(pilot, q, name).write(path, encoding="UTF-8", xml_declaration=True)
    return path


# --- the arm-collective mechanism, with its laws, grasp, sensors and seat motion ---------------

#: axes of pilotdyn's own joint coordinates (their order in each joint)
_ARM_JOINT_AXES = {"shoulder": ("x", "y", "z"), "wrist": ("x", "y")}
# PinJoints turn about their frames' z: the grip's frames carry its x (the handle axis) on z
_X_ON_Z = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _orientation(R) -> str:
    """OpenSim's ``orientation`` of a frame: body-fixed X-Y-Z angles, rad."""
    import warnings

    from scipy.spatial.transform import Rotation

    with warnings.catch_warnings():  # at gimbal lock any of the equivalent angle triples is right
        warnings.simplefilter("ignore", UserWarning)
        return _v(Rotation.from_matrix(np.asarray(R, dtype=float)).as_euler("XYZ"))


def _offset_frame(parent_el, name, socket_parent, placement):
    f = _sub(parent_el, "PhysicalOffsetFrame", name=name)
    _sub(f, "socket_parent", socket_parent)
    _sub(f, "translation", _v(placement.translation))
    _sub(f, "orientation", _orientation(placement.rotation))
    return f


def _coordinate(coords_el, name, kind, default=0.0, prescribed=None):
    c = _sub(coords_el, "Coordinate", name=name)
    _sub(c, "default_value", f"{default:.17g}")
    _sub(c, "default_speed_value", "0")
    _sub(c, "range", "-100 100" if kind == "translational" else "-3.14159265358979 3.14159265358979")
    _sub(c, "clamped", "false")
    _sub(c, "locked", "false")
    if prescribed is not None:
        t, x = prescribed
        fn = _sub(c, "prescribed_function")
        sp = _sub(fn, "SimmSpline")
        _sub(sp, "x", _v(t))
        _sub(sp, "y", _v(x))
        _sub(c, "prescribed", "true")
    return c


def _transform_axes(st, rotations, translations):
    """SpatialTransform: rotations [(coordinate or None, axis)], translations likewise."""
    for kind, items in (("rotation", rotations), ("translation", translations)):
        for i, (cname, axis) in enumerate(items):
            ta = _sub(st, "TransformAxis", name=f"{kind}{i + 1}")
            _sub(ta, "coordinates", cname or "")
            _sub(ta, "axis", _AXES[axis])
            fn = _sub(ta, "function")
            if cname is None:
                _sub(_sub(fn, "Constant"), "value", "0")
            else:
                _sub(_sub(fn, "LinearFunction"), "coefficients", "1 0")


def arm_osim_tree(mechanism, law, mounts=(), seat_time=None, seat_position=None, gravity=(0.0, 0.0, -9.80665),
                  name: str = "pilotdyn_arm_collective") -> ET.ElementTree:
    """The OpenSim document of pilotdyn's arm-collective mechanism, its law and its test.

    Ground is the world (X forward, Y left, Z up). A ``seat`` body hangs on ground by a
    ``CustomJoint`` of three translations ``seat_tx``, ``seat_ty``, ``seat_tz`` (m), each
    *prescribed* (``Coordinate`` ``prescribed_function``, a ``SimmSpline`` through the
    record's ``seat/position`` samples, or zero). On the seat: ``shoulder`` (``CustomJoint``,
    rotations ``shoulder_x``, ``shoulder_y``, ``shoulder_z`` about the joint frame's x, y, z,
    body-fixed) carrying ``upper_arm``; ``elbow`` (``PinJoint``, ``elbow_z``) carrying
    ``forearm``; ``wrist`` (``CustomJoint``, ``wrist_x`` then ``wrist_y``) carrying ``hand``;
    ``grip`` (``PinJoint`` about the handle axis, ``grip``) carrying ``handle``, the grip head;
    ``collective`` (``PinJoint`` about the hinge, ``collective``) carrying ``collective``, the
    bar. Every body frame is pilotdyn's joint frame, every coordinate is zero in the initial
    configuration. The grasp is a ``WeldConstraint`` ``grasp`` of the grip head on the
    collective. The law is one ``SpringGeneralizedForce`` per law coordinate: ``stiffness`` k,
    ``viscosity`` r and, for the preload, ``rest_length = -m0 / k`` (OpenSim's generalised
    force ``-k (q - rest_length) - r q̇`` is then pilotdyn's ``-(m0 + k q + r q̇)``). Each
    sensor is a ``PhysicalOffsetFrame`` ``<name>_imu_frame`` on its body with an ``IMU``
    component ``<name>_imu``.

    Parameters
    ----------
    mechanism : pilotdyn.model.mechanism.Mechanism
        Built by :func:`pilotdyn.model.mechanism.build_mechanism`.
    law : pilotdyn.model.laws.JointLaw
        The law the springs carry (preload included, e.g. the experiment's imposed law).
    mounts : sequence of ImuMount
        Sensor mountings (offsets in the joint frames of their segments).
    seat_time : ndarray of shape (n,), optional
        s, the seat motion's times (from 0).
    seat_position : ndarray of shape (n, 3), optional
        m, world, the seat's displacement (zero at the first sample); omitted: the seat stays.
    gravity : array_like of shape (3,)
        m/s^2, world.
    name : str
        The ``Model`` element's name.

    Returns
    -------
    xml.etree.ElementTree.ElementTree
        The indented ``OpenSimDocument`` (version 40000).

    Raises
    ------
    ConfigurationError
        If the law is not linear (``lv`` family), a coordinate has a preload but no stiffness
        (no rest length can express it), or the mechanism is not pilotdyn's own.
    """
    _check_exportable(mechanism, law)
    doc = ET.Element("OpenSimDocument", Version="40000")
    model = _model_element(doc, name, "pilotdyn: the arm-collective mechanism (docs/mechanism.md, docs/opensim.md)",
                           _v(gravity))
    _arm_bodies(_sub(_sub(model, "BodySet", name="bodyset"), "objects"), mechanism)
    _arm_joints(_sub(_sub(model, "JointSet", name="jointset"), "objects"), mechanism,
                _seat_prescription(seat_time, seat_position))
    _grasp(_sub(_sub(model, "ConstraintSet", name="constraintset"), "objects"), mechanism.constraint)
    _law_forces(_sub(_sub(model, "ForceSet", name="forceset"), "objects"), law)
    _imu_frames(_sub(model, "components"), mounts)
    ET.indent(doc)
    return ET.ElementTree(doc)


def _check_exportable(mechanism, law) -> None:
    """:class:`ConfigurationError` unless the mechanism is pilotdyn's own and the law linear."""
    from ..errors import ConfigurationError
    from ..model.mechanism import COORDINATES

    if mechanism.pose is None:
        raise ConfigurationError("only pilotdyn's own mechanism is exported; an .osim arm model is one already")
    if not law.is_linear:
        raise ConfigurationError(f"law {law.kind} is not linear: a SpringGeneralizedForce carries the lv laws "
                                 "(lvi, lvo, with or without bias) only")
    if tuple(COORDINATES) != tuple(mechanism.model.names[1:]):  # construction invariant
        raise RuntimeError("unexpected mechanism coordinates")


def _arm_bodies(bodies, mechanism) -> None:
    """The ``seat`` (a nominal 1 kg: its motion is prescribed) and the five moving bodies,
    each with the mass properties of the mechanism's body (body frame = joint frame)."""
    seat = _sub(bodies, "Body", name="seat")
    _sub(seat, "mass", "1")
    _sub(seat, "mass_center", "0 0 0")
    _sub(seat, "inertia", "0.01 0.01 0.01 0 0 0")
    for body in ("upper_arm", "forearm", "hand", "handle", "collective"):
        inertia = mechanism.model.inertias[mechanism.body_joints[body]]
        _body(bodies, body, inertia.mass, inertia.lever, inertia.inertia)


def _seat_prescription(seat_time, seat_position) -> list:
    """The ``(time, displacement)`` samples of ``seat_tx``, ``seat_ty``, ``seat_tz``: the
    record's, from zero at its first sample, or zero over 1 s when there is none."""
    if seat_position is None:
        return [(np.array([0.0, 1.0]), np.zeros(2))] * 3
    x = np.asarray(seat_position, dtype=float)
    t = np.asarray(seat_time, dtype=float) - float(seat_time[0])
    return [(t, x[:, i] - x[0, i]) for i in range(3)]


def _arm_joint(joints, kind, jname, parent, child, coords, rotations=None, translations=None, prescribed=None):
    """One joint of the arm model: ``parent`` and ``child`` are ``(path, placement)`` of its
    offset frames, ``coords`` ``[(name, 'rotational' | 'translational')]``; a
    ``CustomJoint`` also has its ``SpatialTransform`` (:func:`_transform_axes`)."""
    j = _sub(joints, kind, name=jname)
    _sub(j, "socket_parent_frame", f"{jname}_parent")
    _sub(j, "socket_child_frame", f"{jname}_child")
    cs = _sub(j, "coordinates")
    for i, (cname, ckind) in enumerate(coords):
        _coordinate(cs, cname, ckind, prescribed=None if prescribed is None else prescribed[i])
    fr = _sub(j, "frames")
    _offset_frame(fr, f"{jname}_parent", *parent)
    _offset_frame(fr, f"{jname}_child", *child)
    if kind == "CustomJoint":
        _transform_axes(_sub(j, "SpatialTransform"), rotations, translations)


def _arm_joints(joints, mechanism, seat_prescribed) -> None:
    """The seat's prescribed translations, then shoulder, elbow, wrist, grip and collective
    at the mechanism's joint placements (each body frame is its joint frame)."""
    m = mechanism.model
    jp = {m.names[i]: m.jointPlacements[i] for i in range(1, m.njoints)}
    identity = type(jp["shoulder_x"]).Identity()
    on_z = type(identity)(_X_ON_Z, np.zeros(3))
    _arm_joint(joints, "CustomJoint", "seat", ("/ground", identity), ("/bodyset/seat", identity),
               [(f"seat_t{a}", "translational") for a in "xyz"],
               rotations=[(None, "x"), (None, "y"), (None, "z")],
               translations=[(f"seat_t{a}", a) for a in "xyz"], prescribed=seat_prescribed)
    _arm_joint(joints, "CustomJoint", "shoulder", ("/bodyset/seat", jp["shoulder_x"]), ("/bodyset/upper_arm", identity),
               [(f"shoulder_{a}", "rotational") for a in "xyz"],
               rotations=[(f"shoulder_{a}", a) for a in "xyz"], translations=[(None, a) for a in "xyz"])
    _arm_joint(joints, "PinJoint", "elbow", ("/bodyset/upper_arm", jp["elbow_z"]), ("/bodyset/forearm", identity),
               [("elbow_z", "rotational")])
    _arm_joint(joints, "CustomJoint", "wrist", ("/bodyset/forearm", jp["wrist_x"]), ("/bodyset/hand", identity),
               [(f"wrist_{a}", "rotational") for a in "xy"],
               rotations=[("wrist_x", "x"), ("wrist_y", "y"), (None, "z")], translations=[(None, a) for a in "xyz"])
    _arm_joint(joints, "PinJoint", "grip", ("/bodyset/hand", jp["grip"] * on_z), ("/bodyset/handle", on_z),
               [("grip", "rotational")])
    _arm_joint(joints, "PinJoint", "collective", ("/bodyset/seat", jp["collective"]),
               ("/bodyset/collective", identity), [("collective", "rotational")])


def _grasp(constraints, constraint) -> None:
    """The grasp: a ``WeldConstraint`` of the grip head on the collective at the mechanism's
    constraint placements."""
    w = _sub(constraints, "WeldConstraint", name="grasp")
    _sub(w, "isEnforced", "true")
    _sub(w, "socket_frame1", "grasp_on_handle")
    _sub(w, "socket_frame2", "grasp_on_collective")
    fr = _sub(w, "frames")
    _offset_frame(fr, "grasp_on_handle", "/bodyset/handle", constraint.joint1_placement)
    _offset_frame(fr, "grasp_on_collective", "/bodyset/collective", constraint.joint2_placement)


def _law_forces(forces, law) -> None:
    """One ``SpringGeneralizedForce`` per law coordinate: stiffness k, viscosity r,
    ``rest_length = -m0 / k``; :class:`ConfigurationError` for a preload without stiffness."""
    from ..errors import ConfigurationError
    from ..model.mechanism import LAW_COORDINATES

    k, r, m0 = law.stiffness, law.damping, law.preload
    for i, cname in enumerate(LAW_COORDINATES):
        if k[i] == 0.0 and m0[i] != 0.0:
            raise ConfigurationError(f"coordinate {cname}: a preload m0 = {m0[i]:g} N m with no stiffness "
                                     "cannot be a SpringGeneralizedForce's rest length")
        s = _sub(forces, "SpringGeneralizedForce", name=f"law_{cname}")
        _sub(s, "coordinate", cname)
        _sub(s, "stiffness", f"{k[i]:.17g}")
        _sub(s, "rest_length", f"{(-m0[i] / k[i] if k[i] else 0.0):.17g}")
        _sub(s, "viscosity", f"{r[i]:.17g}")


def _imu_frames(components, mounts) -> None:
    """Per mounting, a ``PhysicalOffsetFrame`` ``<name>_imu_frame`` on its body and an ``IMU``
    ``<name>_imu`` on it."""
    for mount in mounts:
        frame = _sub(components, "PhysicalOffsetFrame", name=f"{mount.name}_imu_frame")
        _sub(frame, "socket_parent", f"/bodyset/{mount.segment}")
        _sub(frame, "translation", _v(mount.offset))
        _sub(frame, "orientation", _orientation(mount.rotation_matrix))
        imu = _sub(components, "IMU", name=f"{mount.name}_imu")
        _sub(imu, "socket_frame", f"/{mount.name}_imu_frame")


def write_arm_osim(path, mechanism, law, mounts=(), seat_time=None, seat_position=None,
                   gravity=(0.0, 0.0, -9.80665), name: str = "pilotdyn_arm_collective") -> Path:
    """Write :func:`arm_osim_tree` to ``path`` (.osim), atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.osim`` file to write (UTF-8 XML); replaced only once fully written.
    mechanism : pilotdyn.model.mechanism.Mechanism
    law : pilotdyn.model.laws.JointLaw
    mounts : sequence of ImuMount
    seat_time : ndarray of shape (n,), optional
        s.
    seat_position : ndarray of shape (n, 3), optional
        m, world.
    gravity : array_like of shape (3,)
        m/s^2, world.
    name : str
        The ``Model`` element's name.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    from .files import atomic_path

    tree = arm_osim_tree(mechanism, law, mounts, seat_time, seat_position, gravity, name)
    path = Path(path)
    with atomic_path(path) as tmp:
        tree.write(tmp, encoding="UTF-8", xml_declaration=True)
    return path


def simulate_arm_osim(path, duration: float, sample_rate: float, accuracy: float = 1e-10,
                      seat: str = "seat", collective: str = "collective", progress: bool | None = None):
    """Simulate an arm-collective .osim model in OpenSim and record pilotdyn's channels.

    OpenSim's ``Manager`` integrates the model's forward dynamics (its own integrator,
    accuracy ``accuracy``) from the initial pose at rest; the seat follows its prescribed
    coordinates. At each sample: the seat body's displacement and acceleration (world), the
    collective coordinate (from its initial value), and for every ``IMU`` component
    ``<name>_imu`` its ``accelerometer_signal`` (specific force) and ``gyroscope_signal``
    (sensor axes) and its frame's position and orientation in ground.

    Parameters
    ----------
    path : str or os.PathLike
        The .osim model (e.g. :func:`write_arm_osim`'s, or a user's built the same way).
    duration : float
        s, at most the seat motion's length.
    sample_rate : float
        Hz.
    accuracy : float
        The integrator's accuracy setting.
    seat, collective : str
        Names of the seat body (``ground`` if the seat does not move) and of the collective
        joint.
    progress : bool, optional
        Progress bar (default: when standard error is a terminal).

    Returns
    -------
    pilotdyn.simulation.experiment.Experiment
        ``source`` ``"opensim"``, no truth, the mountings of the IMU frames (body, offset and
        rotation in its frame), the model's gravity.

    Raises
    ------
    ConfigurationError
        If OpenSim is missing or the model lacks the seat, the collective or IMUs.
    """
    from ..errors import ConfigurationError
    from ..model.osim_arm import opensim_module
    from ..model.sensors import ImuChannels, quaternion_wxyz
    from ..progress import progress_bar
    from ..simulation.experiment import Experiment

    osim = opensim_module()
    model = osim.Model(str(path))
    state = model.initSystem()
    imus = _imu_components(osim, model)
    if not imus:
        raise ConfigurationError(f"{path}: the model has no IMU component")
    if not model.getJointSet().contains(collective):
        raise ConfigurationError(f"{path}: no joint named {collective!r}")
    coll = model.getJointSet().get(collective).get_coordinates(0)
    seat_body = model.getGround() if seat == "ground" else model.getBodySet().get(seat)
    time = np.arange(int(round(duration * sample_rate)) + 1) / sample_rate
    with progress_bar(duration, progress) as bar:
        out, ch = _integrate(osim, model, state, time, accuracy, seat_body, coll, imus, bar)
    channels = {name: ImuChannels(position=c["p"], orientation=quaternion_wxyz(c["R"]),
                                  specific_force=c["f"], angular_velocity=c["w"]) for name, c in ch.items()}
    return Experiment(time=time, seat_position=out["seat_p"], seat_acceleration=out["seat_a"],
                      collective_angle=out["coll"], imus=channels, mounts=_imu_mounts(osim, imus),
                      source="opensim", gravity=np.asarray(model.getGravity().to_numpy(), dtype=float))


def _imu_components(osim, model) -> dict:
    """The model's ``IMU`` components by channel name (``<name>_imu`` -> ``<name>``)."""
    imus = {}
    for comp in model.getComponentsList():
        if comp.getConcreteClassName() == "IMU":
            name = comp.getName()
            imus[name[:-4] if name.endswith("_imu") else name] = osim.IMU.safeDownCast(comp)
    return imus


def _integrate(osim, model, state, time, accuracy, seat_body, coll, imus, bar):
    """OpenSim's ``Manager`` run from ``state`` over ``time`` (s), the channels at each sample
    (``bar``: the progress bar to advance, :func:`pilotdyn.progress.progress_bar`'s).

    Returns
    -------
    out : dict
        ``seat_p``, ``seat_a`` (n, 3): the seat body's displacement (m) and acceleration
        (m/s^2), ground; ``coll`` (n,): the collective coordinate from its initial value, rad.
    ch : dict of str to dict
        Per IMU, ``p`` (n, 3) m and ``R`` (n, 3, 3) of its frame in ground, ``f`` (n, 3)
        m/s^2 and ``w`` (n, 3) rad/s, its accelerometer and gyroscope signals (sensor axes).
    """
    from ..model.osim_arm import rotation_matrix

    n = time.size
    out = {k: np.empty((n, 3)) for k in ("seat_p", "seat_a")}
    out["coll"] = np.empty(n)
    ch = {name: {"p": np.empty((n, 3)), "R": np.empty((n, 3, 3)), "f": np.empty((n, 3)), "w": np.empty((n, 3))}
          for name in imus}
    vec3 = osim.OutputVec3.safeDownCast
    manager = osim.Manager(model)
    manager.setIntegratorAccuracy(accuracy)
    state.setTime(0.0)
    manager.initialize(state)
    coll0 = coll.getValue(state)
    p0 = np.array(seat_body.getPositionInGround(state).to_numpy())
    for i, t in enumerate(time):
        if i:
            state = manager.integrate(float(t))
        model.realizeAcceleration(state)
        out["seat_p"][i] = np.asarray(seat_body.getPositionInGround(state).to_numpy()) - p0
        out["seat_a"][i] = seat_body.getLinearAccelerationInGround(state).to_numpy()
        out["coll"][i] = coll.getValue(state) - coll0
        for name, imu in imus.items():
            X = osim.PhysicalFrame.safeDownCast(imu.getConnectee("frame")).getTransformInGround(state)
            c = ch[name]
            c["p"][i] = X.p().to_numpy()
            c["R"][i] = rotation_matrix(X)
            c["f"][i] = vec3(imu.getOutput("accelerometer_signal")).getValue(state).to_numpy()
            c["w"][i] = vec3(imu.getOutput("gyroscope_signal")).getValue(state).to_numpy()
        bar.n = float(t)
        bar.refresh()
    return out, ch


def _imu_mounts(osim, imus: dict) -> tuple:
    """The mountings of the IMUs' frames: body, offset and rotation (vector) in its frame."""
    from scipy.spatial.transform import Rotation

    from ..model.osim_arm import rotation_matrix
    from ..model.sensors import ImuMount

    mounts = []
    for name, imu in imus.items():
        frame = osim.PhysicalFrame.safeDownCast(imu.getConnectee("frame"))
        X = frame.findTransformInBaseFrame()
        mounts.append(ImuMount(name, frame.findBaseFrame().getName(), X.p().to_numpy(),
                               Rotation.from_matrix(rotation_matrix(X)).as_rotvec()))
    return tuple(mounts)


def prescribed_seat_motion(seat_time, seat_position):
    """The seat motion an exported model prescribes, as a source for pilotdyn's simulation.

    OpenSim's ``SimmSpline`` through the samples is the natural cubic spline
    (:class:`scipy.interpolate.CubicSpline`, ``bc_type="natural"``; their accelerations agree to
    1e-14 m/s^2);
    velocity and acceleration are its derivatives. With it, :func:`pilotdyn.simulation.
    experiment.simulate` and OpenSim integrate the same test.

    Parameters
    ----------
    seat_time : ndarray of shape (n,)
        s.
    seat_position : ndarray of shape (n, 3)
        m, world, the displacement (its first sample is taken as zero, as in the export).

    Returns
    -------
    callable
        ``(duration, step) -> SeatMotion`` on ``0, step, 2 step, ...``.
    """
    from scipy.interpolate import CubicSpline

    from ..errors import SimulationError
    from ..simulation.excitation import SeatMotion

    t = np.asarray(seat_time, dtype=float) - float(seat_time[0])
    x = np.asarray(seat_position, dtype=float)
    spline = CubicSpline(t, x - x[0], axis=0, bc_type="natural")

    def source(duration: float, step: float):
        if duration > t[-1] * (1 + 1e-12):
            raise SimulationError(f"the prescribed seat motion lasts {t[-1]:.3f} s, {duration:.3f} s asked")
        grid = np.arange(int(round(duration / step)) + 1) * step
        return SeatMotion(time=grid, position=spline(grid), velocity=spline(grid, 1), acceleration=spline(grid, 2))

    return source
