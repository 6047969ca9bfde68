"""Whole pilot: anthropometry (de Leva 1996), placement in the cockpit, SUBJECT.toml, OpenSim."""

import tomllib

import numpy as np
import pytest

from pilotdyn.errors import ConfigurationError, ScenarioError
from pilotdyn.io.opensim import write_osim
from pilotdyn.io.scenario import load_preset, parse_body_model, parse_scenario
from pilotdyn.model.cockpit_full import (
    Cyclic,
    FullCockpit,
    Pedals,
    arm_cockpit,
    parse_cockpit,
)
from pilotdyn.model.pilot import (
    BODIES,
    JOINT_RANGES_DEG,
    JOINTS,
    build_pilot,
    pilot_subject,
)
from pilotdyn.model.placement import TARGETS, place_pilot, subject_toml

SUBJECTS = [("male", 1.755, 78.0), ("female", 1.525, 52.0), ("male", 1.87, 95.0)]


@pytest.fixture(scope="module")
def placed():
    return {s: place_pilot(build_pilot(pilot_subject(*s))) for s in SUBJECTS[:2]}


def test_tables_1_2():
    assert len(BODIES) == 17 and len(JOINTS) == 16
    kinds = {name: kind for name, _, _, kind in JOINTS}
    assert {k for k, v in kinds.items() if v == "revolute"} == {"left_elbow", "right_elbow", "left_knee", "right_knee"}
    m = build_pilot(pilot_subject()).model
    assert m.nq == 6 + 12 * 3 + 4


@pytest.mark.parametrize("sex,height,mass", SUBJECTS)
def test_masses_and_standing_height(sex, height, mass):
    s = pilot_subject(sex, height, mass)
    assert s.mass == pytest.approx(mass, rel=0.01)
    assert s.standing_height == pytest.approx(height, rel=0.03)


def test_arm_numbers_unchanged():
    from pilotdyn.model.anthropometry import arm_segments

    arm = arm_segments("male", 1.75, 75.0)
    s = pilot_subject("male", 1.75, 75.0)
    for name in ("upper_arm", "forearm", "hand"):
        a, p = getattr(arm, name), s.segments[f"left_{name}"]
        assert p.length == a.length and p.mass == a.mass
        assert -p.com[2] == pytest.approx(a.com[0], rel=1e-15)
        # long axis Z (arm: x), sagittal radius about the flexion axis Y (arm: z)
        assert np.allclose(np.diag(p.inertia), np.diag(a.inertia)[[1, 2, 0]], rtol=1e-15)


@pytest.mark.parametrize("kw,field", [({"sex": "other"}, "sex"), ({"height": 2.5}, "height"),
                                      ({"mass": 20.0}, "mass"), ({"age": 90.0}, "age")])
def test_bad_subject(kw, field):
    args = dict(sex="male", height=1.75, mass=75.0) | kw
    with pytest.raises(ScenarioError, match=field):
        pilot_subject(**args)


@pytest.mark.slow
def test_placement_targets_and_ranges(placed):
    for p in placed.values():
        for t in TARGETS:
            assert p.errors[t]["distance"] < 1e-3 and p.errors[t]["angle"] < 1e-3, t
        for name, deg in p.angles_deg().items():
            if name in JOINT_RANGES_DEG:
                lo, hi = JOINT_RANGES_DEG[name]
                assert lo - 1e-9 <= deg <= hi + 1e-9, name
        ck, pos = p.cockpit, p.positions
        assert np.linalg.norm(pos["left_grip"] - ck.collective.handle_point) < 1e-3
        assert np.linalg.norm(pos["right_grip"] - ck.cyclic.grip) < 1e-3
        assert np.linalg.norm(pos["left_ball"] - ck.pedals.left) < 1e-3
        # the oblique power grip: the hand's long axis (wrist to grip) at 60 deg from the handle
        u = pos["left_grip"] - pos["left_hand"]
        angle = np.arccos(u @ ck.collective.handle_axis / np.linalg.norm(u))
        assert abs(angle - np.deg2rad(60.0)) < 2e-3


@pytest.mark.parametrize("cockpit,target", [
    (FullCockpit(pedals=Pedals(left=(1.05, 0.13, -0.30), right=(1.05, -0.13, -0.30))), "left_pedal"),
    (FullCockpit(cyclic=Cyclic(pivot=(0.9, 0.0, -0.3))), "cyclic"),
])
@pytest.mark.slow
def test_unreachable_cockpit_names_the_target(cockpit, target):
    with pytest.raises(ConfigurationError, match=f"target '{target}'") as exc:
        place_pilot(build_pilot(pilot_subject("female", 1.50, 50.0)), cockpit)
    assert "\n" not in str(exc.value)


def test_cockpit_toml_errors():
    with pytest.raises(ScenarioError, match="cyclic.length"):
        parse_cockpit({"cyclic": {"length": -1.0}})
    with pytest.raises(ScenarioError, match="pedals.middle"):
        parse_cockpit({"pedals": {"middle": [0, 0, 0]}})


def test_subject_toml_drives_the_arm_scenario(placed):
    p = placed[SUBJECTS[0]]
    doc = tomllib.loads(subject_toml(p))
    arm_text = subject_toml(p).split("[pilot]")[0]
    preset = load_preset("table5").text
    # the scenario with its [subject]/[arm]/[cockpit] tables replaced by SUBJECT.toml's
    kept = []
    skip = False
    for line in preset.splitlines():
        if line.startswith("["):
            skip = line.strip("[] ").split(".")[0] in ("subject", "arm", "cockpit")
        if not skip:
            kept.append(line)
    scen = parse_scenario("\n".join(kept) + "\n" + arm_text, "test")
    mech = scen.model.build_mechanism()
    # SUBJECT.toml read as a body model on its own ([pilot] not read) gives the same arm
    alone = parse_body_model(subject_toml(p), "SUBJECT.toml").build_mechanism()
    assert np.array_equal(alone.q0(), mech.q0()) and np.array_equal(alone.pose.handle, mech.pose.handle)
    pos = p.positions
    assert np.allclose(mech.pose.shoulder, pos["left_upper_arm"], atol=1e-12)
    assert np.allclose(mech.pose.elbow, pos["left_forearm"], atol=1e-6)
    assert np.allclose(mech.pose.wrist, pos["left_hand"], atol=1e-6)
    assert doc["pilot"]["total_mass"] == pytest.approx(SUBJECTS[0][2])
    assert arm_cockpit(p).shoulder == pytest.approx(pos["left_upper_arm"])


@pytest.mark.slow
def test_cli_model(tmp_path):
    from pilotdyn.cli import main

    out = tmp_path / "S.toml"
    assert main(["model", "--sex", "female", "--height", "1.525", "--mass", "52", "-o", str(out),
                 "--png", str(tmp_path / "s.png"), "--osim", str(tmp_path / "s.osim")]) == 0
    assert tomllib.loads(out.read_text())["subject"]["sex"] == "female"
    assert (tmp_path / "s.png").stat().st_size > 0 and (tmp_path / "s.osim").stat().st_size > 0
    assert not list(tmp_path.glob("*.tmp*"))


def test_opensim_model(placed, tmp_path):
    osim = pytest.importorskip("opensim")
    p = placed[SUBJECTS[0]]
    path = write_osim(tmp_path / "pilot.osim", p.pilot, p.q)
    model = osim.Model(str(path))
    state = model.initSystem()
    assert model.getTotalMass(state) == pytest.approx(p.pilot.subject.mass, rel=1e-12)
    for body in ("left_upper_arm", "left_forearm", "left_hand"):  # shoulder, elbow, wrist (hand)
        got = model.getBodySet().get(body).getPositionInGround(state).to_numpy()
        assert np.allclose(got, p.positions[body], atol=1e-6), body
    hand = model.getBodySet().get("left_hand")
    grip = hand.findStationLocationInGround(state, osim.Vec3(*(p.pilot.subject.points["left_grip"]
                                                              - p.pilot.subject.points["left_wrist"]))).to_numpy()
    assert np.allclose(grip, p.positions["left_grip"], atol=1e-6)


@pytest.mark.parametrize("sex, height", [("female", 1.50), ("female", 1.65), ("female", 1.80),
                                         ("male", 1.60), ("male", 1.75), ("male", 1.90), ("male", 1.95)])
@pytest.mark.slow
def test_placement_succeeds_across_statures(sex, height):
    """The default cockpit seats pilots from 1.50 to 1.95 m (BMI 22) within 1 mm of every target,
    the thighs out of the seat pan.

    The 1.95 m male needs the finer continuation (FINE_STAGES) that the placement falls back on.
    Without the thighs' contact the knee centres of the short pilots were below the pan (1.52 m
    female: 6.5 cm, the thighs through it); they now bring the pedals aft (1.50 m female 18 cm,
    1.60 m male and 1.65 m female 6 cm, measured 2026-12-15); taller pilots are untouched.
    """
    from pilotdyn.model.pilot import THIGH_UNDERSIDE_DEPTH, build_pilot, pilot_subject
    from pilotdyn.model.placement import place_pilot

    placement = place_pilot(build_pilot(pilot_subject(sex, height, 22.0 * height**2)))
    assert max(e["distance"] for e in placement.errors.values()) <= 1e-3
    assert max(e["angle"] for e in placement.errors.values()) <= 1e-3
    n = placement.cockpit.seat.pan_normal
    for side in ("left", "right"):
        # the back of the thigh on or above the pan, so the knee centre a thigh's depth above it
        assert n @ placement.positions[f"{side}_thigh_underside"] >= -1e-3
        assert n @ placement.positions[f"{side}_shank"] >= THIGH_UNDERSIDE_DEPTH * height - 1e-3
        assert n @ placement.positions[f"{side}_thigh"] > 0.0                 # hip centres above it
    default_pedals = np.array([0.82, 0.13, -0.26])
    shift = default_pedals[0] - placement.cockpit.pedals.left[0]
    assert shift == pytest.approx(placement.pedal_shift, abs=1e-12) and 0.0 <= shift <= 0.20
    if height >= 1.75:
        assert placement.pedal_shift == 0.0


@pytest.mark.slow
def test_scenario_names_a_subject_file(tmp_path):
    """`pilotdyn model` output drives the arm experiment; the experiment file stays self-contained."""
    from pilotdyn.cli import main
    from pilotdyn.io.hdf5 import read_experiment

    subject = tmp_path / "SUBJECT.toml"
    assert main(["model", "--sex", "female", "--height", "1.60", "--mass", "56", "-o", str(subject)]) == 0
    text = load_preset("table5").text.replace("duration = 30.0", 'duration = 2.0\nsubject_file = "SUBJECT.toml"')
    scen = tmp_path / "s.toml"
    scen.write_text(text)
    out = tmp_path / "e.h5"
    assert main(["simulate", str(scen), "-o", str(out)]) == 0
    exp = read_experiment(out)
    parsed = parse_scenario(exp.scenario)  # no file needed any more
    assert parsed.model.segments.sex == "female" and abs(parsed.model.segments.height - 1.60) < 1e-12
    placed = tomllib.loads(subject.read_text())
    np.testing.assert_allclose(parsed.model.cockpit.shoulder, placed["cockpit"]["shoulder"])
    clash = tmp_path / "clash.toml"
    clash.write_text(text + "\n[subject]\nsex = \"male\"\n")
    with pytest.raises(ScenarioError, match="subject"):
        from pilotdyn.io.scenario import load_scenario
        load_scenario(clash)
