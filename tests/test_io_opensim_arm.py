"""OpenSim interoperability: the arm-collective export, OpenSim's simulation of it, and the
round trip export -> OpenSim -> interchange file -> identify --model ARM.osim."""

import json
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
from conftest import mechanism_of, short
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation
from test_io_interchange import write_interchange

from pilotdyn.cli import main
from pilotdyn.errors import ConfigurationError
from pilotdyn.model.dynamics import imposed_law
from pilotdyn.simulation.excitation import seat_motion
from pilotdyn.simulation.experiment import simulate

pytest.importorskip("opensim")

from pilotdyn.io.opensim import prescribed_seat_motion, simulate_arm_osim, write_arm_osim  # noqa: E402
from pilotdyn.model.osim_arm import load_osim_arm, rotation_matrix  # noqa: E402

DURATION, RATE = 2.0, 200.0
G = np.array([0.0, 0.0, -9.81])  # OpenSim's customary gravity, not pilotdyn's standard one


def _rel_rms(a, b):
    """RMS of a - b over the RMS of b about its mean."""
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean((b - b.mean(axis=0)) ** 2)))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """table6's mechanism and law (preload for 9.81) with 2.5 s of seat motion, as .osim."""
    s = short("table6", duration=DURATION)
    mech = mechanism_of(s)
    law = imposed_law(mech, s.test.law, G)
    sm = seat_motion(s.test.excitation, DURATION + 0.5, 1.0 / RATE)
    path = tmp_path_factory.mktemp("osim") / "ARM.osim"
    write_arm_osim(path, mech, law, s.model.mounts, sm.time, sm.position, gravity=G)
    return s, mech, law, sm, path


@pytest.fixture(scope="module")
def opensim_run(exported):
    s, mech, law, sm, path = exported
    return simulate_arm_osim(path, DURATION, RATE, accuracy=1e-11, progress=False)


def test_rotation_matrix_of_a_simtk_transform():
    """The one reader of a SimTK rotation (osim_arm's placements, io.opensim's IMU frames)
    against scipy's rotation of the same angle about the same axis."""
    import opensim as osim

    axis, angle = np.array([1.0, 2.0, 3.0]), 0.7
    R = osim.Rotation()
    R.setRotationFromAngleAboutNonUnitVector(angle, osim.Vec3(*axis))
    M = rotation_matrix(osim.Transform(R, osim.Vec3(0.1, 0.2, 0.3)))
    assert_allclose(M, Rotation.from_rotvec(angle * axis / np.linalg.norm(axis)).as_matrix(), atol=1e-15)


def test_export_reads_back_as_the_same_mechanism(exported):
    s, mech, law, sm, path = exported
    arm = load_osim_arm(path)
    m2 = arm.mechanism
    q = np.random.default_rng(3).uniform(-0.3, 0.3, 8)
    M1 = pin.crba(mech.model, mech.model.createData(), q)
    M2 = pin.crba(m2.model, m2.model.createData(), q)
    assert_allclose(M2, M1, atol=1e-14 * np.abs(M1).max())
    assert_allclose(m2.closure_jacobian(q), mech.closure_jacobian(q), atol=1e-13)
    assert_allclose(arm.gravity, G)
    assert m2.coordinate_names == mech.coordinate_names
    for a, b in zip(arm.mounts, s.model.mounts):
        assert (a.name, a.segment) == (b.name, b.segment)
        assert_allclose(a.offset, b.offset, atol=1e-15)
        assert_allclose(a.rotation_matrix, b.rotation_matrix, atol=1e-14)
    root = ET.parse(path).getroot()
    springs = {e.findtext("coordinate"): e for e in root.iter("SpringGeneralizedForce")}
    assert len(springs) == 6
    for i, c in enumerate(mech.coordinate_names[:6]):  # bias through the rest length
        k, rest = float(springs[c].findtext("stiffness")), float(springs[c].findtext("rest_length"))
        assert_allclose(-k * rest, law.preload[i], rtol=1e-12, atol=1e-15)


def test_opensim_simulates_what_pilotdyn_simulates(exported, opensim_run):
    """OpenSim's Manager and IMU components against pilotdyn's RK4 on the same seat motion:
    within 1e-3 of each channel's RMS (bench/osim_round_trip.py: collective 5.5e-6, IMU channels
    3.6e-4 at most, pilotdyn's 5 ms step being most of it)."""
    s, mech, law, sm, path = exported
    ref = simulate(mech, law, prescribed_seat_motion(sm.time, sm.position), s.model.mounts, duration=DURATION,
                   sample_rate=RATE, gravity=G, preload="law", progress=False)
    o = opensim_run
    assert _rel_rms(o.collective_angle, ref.collective_angle) < 1e-4
    assert_allclose(o.seat_position, ref.seat_position, atol=1e-12)
    for name in ("upper_arm", "forearm"):
        for channel in ("position", "orientation", "specific_force", "angular_velocity"):
            assert _rel_rms(getattr(o.imus[name], channel), getattr(ref.imus[name], channel)) < 1e-3, (name, channel)


def _identify(tmp_path, exp, osim_path, law_kind, gravity, extra=()):
    h5 = tmp_path / "opensim.h5"
    write_interchange(h5, exp, gravity=gravity, mounting=None, truth=None)
    out = tmp_path / "RESULT.json"
    assert main(["identify", str(h5), "--law", law_kind, "--model", str(osim_path), "-o", str(out), *extra]) == 0
    return json.loads(out.read_text())


def _check(result, law, tol):
    labels = [p.label for p in law.parameters]
    for p in result["parameters"]:
        if p["name"] not in ("k", "r"):
            continue
        label = f"{p['joint']}.{p['name']}" + ("" if p["coordinate"] == "all" else f"_{p['coordinate']}")
        want = law.values[labels.index(label)]
        assert abs(p["value"] / want - 1) < tol, (label, p["value"], want)


def test_round_trip_identify_the_opensim_record_with_the_osim_model(exported, opensim_run, tmp_path):
    """export -> OpenSim simulates (IMU components) -> interchange file (mounting and gravity
    from the model) -> identify --model ARM.osim: k and r within 0.1 %."""
    s, mech, law, sm, path = exported
    res = _identify(tmp_path, opensim_run, path, "lvi-bias", G)
    _check(res, law, 1e-3)
    assert res["model"]["kind"] == "osim" and res["model"]["path"] == str(path)
    import hashlib

    assert res["model"]["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert [p["model_coordinate"] for p in res["parameters"] if p["joint"] == "wrist"][0] == ["wrist_x", "wrist_y"]
    assert_allclose(res["gravity"], G)


# --- a second geometry, built directly as an .osim ------------------------------------------

def _pose(frame):
    t = np.array([float(x) for x in frame.findtext("translation").split()])
    R = Rotation.from_euler("XYZ", [float(x) for x in frame.findtext("orientation").split()]).as_matrix()
    return pin.SE3(R, t)


def _set_pose(frame, X):
    import warnings

    frame.find("translation").text = " ".join(f"{x:.17g}" for x in X.translation)
    with warnings.catch_warnings():  # at gimbal lock any equivalent angle triple is right
        warnings.simplefilter("ignore", UserWarning)
        angles = Rotation.from_matrix(X.rotation).as_euler("XYZ")
    frame.find("orientation").text = " ".join(f"{x:.17g}" for x in angles)


def _other_geometry(src, dst):
    """Another arm: the upper arm's body frame away from the shoulder centre and turned, the
    shoulder's axes tilted and in the order z, x, y, the wrist's swapped (y, then an axis off
    the frame's x and not orthogonal to y), the elbow with a non-zero initial value; segment
    lengths from another subject."""
    tree = ET.parse(src)
    root = tree.getroot()
    frames = {f.get("name"): f for f in root.iter("PhysicalOffsetFrame")}
    # shoulder: both offset frames turned by T (the same pose, other axes), axes z, x, y
    T = pin.SE3(Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix(), np.zeros(3))
    _set_pose(frames["shoulder_parent"], _pose(frames["shoulder_parent"]) * T)
    shoulder = next(j for j in root.iter("CustomJoint") if j.get("name") == "shoulder")
    axes = [ta for ta in shoulder.iter("TransformAxis") if ta.get("name").startswith("rotation")]
    for ta, (c, ax) in zip(axes, (("shoulder_z", "0 0 1"), ("shoulder_x", "1 0 0"), ("shoulder_y", "0 1 0"))):
        ta.find("coordinates").text, ta.find("axis").text = c, ax
    # the upper arm's body frame moved by Y: everything expressed in it re-expressed
    Y = pin.SE3(Rotation.from_rotvec([0.1, 0.4, -0.3]).as_matrix(), np.array([0.05, -0.02, 0.03]))
    _set_pose(frames["shoulder_child"], Y.inverse() * T)
    for name in ("elbow_parent", "upper_arm_imu_frame"):
        _set_pose(frames[name], Y.inverse() * _pose(frames[name]))
    body = next(b for b in root.iter("Body") if b.get("name") == "upper_arm")
    c = np.array([float(x) for x in body.findtext("mass_center").split()])
    body.find("mass_center").text = " ".join(f"{x:.17g}" for x in Y.inverse().act(c))
    i = [float(x) for x in body.findtext("inertia").split()]
    Ic = np.array([[i[0], i[3], i[4]], [i[3], i[1], i[5]], [i[4], i[5], i[2]]])
    Ic = Y.rotation.T @ Ic @ Y.rotation
    body.find("inertia").text = " ".join(f"{x:.17g}" for x in (Ic[0, 0], Ic[1, 1], Ic[2, 2], Ic[0, 1], Ic[0, 2], Ic[1, 2]))
    # the elbow: initial value 0.25 rad, its parent frame turned back by it (same initial pose)
    d = 0.25
    _set_pose(frames["elbow_parent"], _pose(frames["elbow_parent"]) * pin.SE3(Rotation.from_rotvec([0, 0, -d]).as_matrix(), np.zeros(3)))
    for co in root.iter("Coordinate"):
        if co.get("name") == "elbow_z":
            co.find("default_value").text = repr(d)
    for f in root.iter("SpringGeneralizedForce"):
        if f.findtext("coordinate") == "elbow_z":
            f.find("rest_length").text = repr(d + float(f.findtext("rest_length")))
    # the wrist: y first, then x
    wrist = next(j for j in root.iter("CustomJoint") if j.get("name") == "wrist")
    axes = [ta for ta in wrist.iter("TransformAxis") if ta.get("name").startswith("rotation")]
    for ta, (c, ax) in zip(axes[:2], (("wrist_y", "0 1 0"), ("wrist_x", "1 0.15 0.05"))):
        ta.find("coordinates").text, ta.find("axis").text = c, ax
    tree.write(dst, encoding="UTF-8", xml_declaration=True)


def test_round_trip_on_another_geometry(tmp_path):
    """An arm pilotdyn's placement would not build (other subject's lengths, tilted and
    reordered joint axes, a body frame off its joint, a non-zero initial value), no gravity:
    OpenSim simulates it, identify --model reads the .osim and finds k and r within 0.1 %."""
    from dataclasses import replace

    from pilotdyn.model.anthropometry import arm_segments

    s = short("table5", duration=DURATION)
    body = replace(s.model, segments=arm_segments("female", 1.62, 58.0, {"upper_arm": {"length": 0.33}}), mounts=())
    mech = body.build_mechanism()
    sm = seat_motion(s.test.excitation, DURATION + 0.5, 1.0 / RATE)
    base = tmp_path / "base.osim"
    write_arm_osim(base, mech, s.test.law, body.mounts, sm.time, sm.position, gravity=np.zeros(3))
    other = tmp_path / "OTHER.osim"
    _other_geometry(base, other)
    arm = load_osim_arm(other)
    assert arm.mechanism.coordinate_names[:3] == ("shoulder_z", "shoulder_x", "shoulder_y")
    assert arm.mechanism.coordinate_names[4:6] == ("wrist_y", "wrist_x")
    assert_allclose(arm.initial_values[3], 0.25)
    # the axes are the model's: shoulder slot x turns about the tilted z axis
    exp = simulate_arm_osim(other, DURATION, RATE, accuracy=1e-11, progress=False)
    assert np.std(exp.collective_angle) > 1e-4
    res = _identify(tmp_path, exp, other, "lvi", np.zeros(3))
    # the law the springs carry, by pilotdyn's slots: lvi is isotropic, so the same values
    _check(res, s.test.law, 1e-3)
    named = {(p["joint"], p["name"]): p["model_coordinate"] for p in res["parameters"]}
    assert named[("shoulder", "k")] == ["shoulder_z", "shoulder_x", "shoulder_y"]
    assert res["model"]["law_coordinates"]["elbow_z"]["initial_value"] == pytest.approx(0.25)


def test_unrepresentable_model_is_one_error_naming_the_element(exported, tmp_path):
    s, mech, law, sm, path = exported
    root = ET.parse(path)
    for ta in root.getroot().iter("TransformAxis"):
        if ta.findtext("coordinates") == "wrist_x":
            fn = ta.find("function")
            fn.clear()
            ET.SubElement(ET.SubElement(fn, "LinearFunction"), "coefficients").text = "2 0"
    bad = tmp_path / "bad.osim"
    root.write(bad, encoding="UTF-8", xml_declaration=True)
    with pytest.raises(ConfigurationError, match="joint 'wrist'.*rotation1.*LinearFunction 2 0"):
        load_osim_arm(bad)
    text = path.read_text().replace('<PinJoint name="elbow">', '<PinJoint name="elbow_r">')
    renamed = tmp_path / "renamed.osim"
    renamed.write_text(text.replace("</PinJoint>", "</PinJoint>", 1))
    with pytest.raises(ConfigurationError, match="no joint named 'elbow'"):
        load_osim_arm(renamed)
    mapping = tmp_path / "map.toml"
    mapping.write_text('[joints]\nelbow = "elbow_r"\n')
    from pilotdyn.model.osim_arm import read_mapping

    assert load_osim_arm(renamed, read_mapping(mapping)).joints["elbow"] == "elbow_r"


def test_export_osim_command_and_model_option_on_every_command(tmp_path, capsys):
    """pilotdyn export-osim writes what the file holds (law, mounts, seat motion, gravity);
    reconstruct and validate take --model ARM.osim and record it."""
    from pilotdyn.io.hdf5 import write_experiment
    from pilotdyn.simulation.run import run_scenario

    s = short("table6", duration=3.0)  # validate's subspace model needs 2 s after the 1 s trim
    exp = run_scenario(s, progress=False)
    h5 = tmp_path / "EXP.h5"
    write_experiment(h5, exp)
    osim_path = tmp_path / "ARM.osim"
    assert main(["export-osim", str(h5), "-o", str(h5)]) == 2  # never onto an input
    assert main(["export-osim", str(h5), "-o", str(osim_path)]) == 0
    arm = load_osim_arm(osim_path)
    assert [m.name for m in arm.mounts] == ["upper_arm", "forearm"]
    assert_allclose(arm.gravity, exp.truth.gravity)
    root = ET.parse(osim_path).getroot()
    spline = next(c for c in root.iter("Coordinate") if c.get("name") == "seat_tz").find("prescribed_function")
    assert_allclose([float(x) for x in spline.findtext("SimmSpline/y").split()],
                    exp.seat_position[:, 2] - exp.seat_position[0, 2], atol=1e-15)
    rest = {f.findtext("coordinate"): -float(f.findtext("stiffness")) * float(f.findtext("rest_length"))
            for f in root.iter("SpringGeneralizedForce")}
    assert_allclose([rest[c] for c in arm.mechanism.coordinate_names[:6]], exp.truth.law.preload, atol=1e-12)
    motion = tmp_path / "MOTION.h5"
    assert main(["reconstruct", str(h5), "--model", str(osim_path), "-o", str(motion)]) == 0
    import h5py

    with h5py.File(motion) as f:
        assert json.loads(f.attrs["model"])["kind"] == "osim"
    result = tmp_path / "RESULT.json"
    assert main(["identify", str(h5), "--law", "lvi-bias", "--motion", "truth", "--model", str(osim_path),
                 "-o", str(result)]) == 0
    out = tmp_path / "val"
    assert main(["validate", str(result), str(h5), "--model", str(osim_path), "-o", str(out)]) == 0
    data = json.loads((out / "validation.json").read_text())
    assert data["model"]["sha256"] == json.loads(result.read_text())["model"]["sha256"]
    assert data["fit_percent"] > 99.9
    assert main(["identify", str(h5), "--law", "lvi", "--motion", "direct", "--model", str(osim_path),
                 "-o", str(tmp_path / "d.json")]) == 2
    assert "--motion direct" in capsys.readouterr().err


def _grasp_on_collective(src, dst):
    """The same arm with the grasp the other way round: the handle on a PinJoint carried by
    the collective, the hand welded to it (as an OpenSim user often builds it)."""
    tree = ET.parse(src)
    root = tree.getroot()
    frames = {f.get("name"): f for f in root.iter("PhysicalOffsetFrame")}
    on_z = _pose(frames["grip_child"])  # the handle's axis on the pin's z
    grip_on_hand = _pose(frames["grip_parent"]) * on_z.inverse()  # the handle frame, on the hand
    frames["grip_parent"].find("socket_parent").text = "/bodyset/collective"
    _set_pose(frames["grip_parent"], _pose(frames["grasp_on_collective"]) * on_z)
    frames["grasp_on_collective"].find("socket_parent").text = "/bodyset/hand"
    _set_pose(frames["grasp_on_collective"], grip_on_hand)
    tree.write(dst, encoding="UTF-8", xml_declaration=True)


def test_round_trip_with_the_hand_welded_to_a_handle_on_the_collective(exported, tmp_path):
    """Grasp (b): the handle on a pin of the collective, the hand welded to it. OpenSim
    simulates that model; identify --model reads it as pilotdyn's tree (the handle's inertia
    with the hand) and finds k and r within 0.1 %."""
    s, mech, law, sm, path = exported
    other = tmp_path / "HANDLE_ON_COLLECTIVE.osim"
    _grasp_on_collective(path, other)
    arm = load_osim_arm(other)
    assert arm.joints["grip"] == "grip"
    # read the other way round: half the collective's inertia on the grip head, the handle on the hand
    assert_allclose(arm.mechanism.model.inertias[8].mass, 0.5 * mech.model.inertias[8].mass)
    assert_allclose(arm.mechanism.model.inertias[7].mass, 0.5 * mech.model.inertias[8].mass)
    assert_allclose(arm.mechanism.model.inertias[6].mass, mech.model.inertias[6].mass + mech.model.inertias[7].mass)
    assert np.max(np.abs(arm.mechanism.closure_residual(arm.mechanism.q0()))) < 1e-12
    exp = simulate_arm_osim(other, DURATION, RATE, accuracy=1e-11, progress=False)
    res = _identify(tmp_path, exp, other, "lvi-bias", G)
    _check(res, law, 1e-3)


def test_accelerometer_accelerations_of_the_opensim_imus(exported, opensim_run):
    """The gyro motion's accelerations from OpenSim's own IMU accelerometers, through the .osim
    mechanism (its body frames apart from the joints'), against the kinematic reconstruction of
    the same exact channels: an independent simulator's specific forces."""
    from dataclasses import replace as _replace

    from pilotdyn.estimation.reconstruction import reconstruct
    from pilotdyn.estimation.smoother import gyro_motion
    from pilotdyn.io.arm_model import load_arm_model, with_mounts

    _, _, _, _, path = exported
    model = load_arm_model(path)
    exp = with_mounts(_replace(opensim_run, mounts=()), model, path)
    assert model.mechanism.body_placements                      # the .osim's body frames are used
    ref = reconstruct(model.mechanism, exp, gravity=G).a
    mid = slice(60, -60)
    acc = gyro_motion(model.mechanism, exp, accelerations="accelerometers", gravity=G).a
    gyro = gyro_motion(model.mechanism, exp).a
    err_acc = _rel_rms(acc[mid], ref[mid])
    assert err_acc < 2e-3, err_acc                    # 2.8e-4 here; the differentiated rates 3.4e-2
    assert err_acc < 0.2 * _rel_rms(gyro[mid], ref[mid])
