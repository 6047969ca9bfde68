"""Measured-data import (issue 7): round trip through Xsens/CSV files, alignment, bad files."""

import json

import numpy as np
import pinocchio as pin
import pytest
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from pilotdyn.cli.parser import build_parser
from pilotdyn.errors import PilotdynError, ScenarioError, XsensFormatError
from pilotdyn.estimation.identification import identify_power_balance
from pilotdyn.estimation.reconstruction import ReconstructionWeights, reconstruct
from pilotdyn.io.hdf5 import read_experiment
from pilotdyn.io.importer import (
    MetadataError,
    global_to_world,
    import_experiment,
    import_with_report,
    integrate_position,
    read_cockpit_csv,
)
from pilotdyn.io.scenario import load_preset, parse_body_model, parse_scenario
from pilotdyn.io.xsens import write_xsens
from pilotdyn.model.mechanism import STANDARD_GRAVITY
from pilotdyn.model.sensors import add_imu_frames
from pilotdyn.simulation.run import run_scenario

HEADING = 30.0        # deg, cockpit forward axis east of north
T0 = 10.0             # s, reference-clock time of the first sample
#: Positions from double integration are not trusted by the reconstruction (docs/import.md).
MEASURED = ReconstructionWeights(position=1e-6)


def _vec(v):
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def write_measured(folder, time, imus, seat_acc, collective, mounts, *, gravity, decimals=8,
                   rotation_error_deg=None, heading="30.0", static="none", mounting="metadata",
                   extra=""):
    """Write a record as MT Manager exports (ENU) + a cockpit CSV + the metadata; return its path."""
    R_WG = global_to_world("ENU", HEADING)
    for name, ch in imus.items():
        R_GS = np.einsum("ji,njk->nik", R_WG, Rotation.from_quat(ch.orientation[:, [1, 2, 3, 0]]).as_matrix())
        quat = Rotation.from_matrix(R_GS).as_quat()[:, [3, 0, 1, 2]]
        write_xsens(folder / f"{name}.txt", {"time": time, "specific_force": ch.specific_force,
                                             "angular_velocity": ch.angular_velocity, "orientation": quat},
                    update_rate_hz=1.0 / (time[1] - time[0]), device_id="00B42D4B",
                    coordinate_system="ENU", decimals=decimals)
    rows = ["# cockpit DAQ", "time [s],seat_acc_x [m/s^2],seat_acc_y [m/s^2],seat_acc_z [m/s^2],"
            "collective_angle [deg]"]
    rows += [f"{T0 + t:.6f},{a[0]:.10g},{a[1]:.10g},{a[2]:.10g},{np.degrees(c):.10g}"
             for t, a, c in zip(time, seat_acc, collective)]
    (folder / "cockpit.csv").write_text("\n".join(rows) + "\n")
    text = (f'name = "round trip"\ngravity = {gravity!r}\n{extra}\n[frame]\nheading_deg = {heading}\n'
            f'[alignment]\nstatic = "{static}"\nmounting = "{mounting}"\n')
    for m in mounts:
        rot = np.degrees(m.rotation) + (0 if rotation_error_deg is None else rotation_error_deg[m.name])
        text += (f'[sensors.{m.name}]\nfile = "{m.name}.txt"\nsegment = "{m.segment}"\n'
                 f"offset = {_vec(m.offset)}\nrotation_deg = {_vec(rot)}\ntime_offset = {T0}\n")
    text += '[seat]\nfile = "cockpit.csv"\n[collective]\nfile = "cockpit.csv"\n'
    path = folder / "meta.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def table5_files(tmp_path_factory):
    s = load_preset("table5").with_test(duration=6.0)
    exp = run_scenario(s, progress=False)
    folder = tmp_path_factory.mktemp("measured")
    meta = write_measured(folder, exp.time, exp.imus, exp.seat_acceleration, exp.collective_angle,
                          exp.mounts, gravity=0.0)
    return s, exp, meta


def test_round_trip_identifies_within_2_percent_of_the_simulated_file(table5_files):
    s, exp, meta = table5_files
    imported, report = import_with_report(meta)
    assert imported.source == "xsens" and imported.truth is None
    assert_allclose(imported.time, exp.time, atol=1e-9)
    assert report.start_time == pytest.approx(T0)
    for name in ("upper_arm", "forearm"):
        a, b = imported.imus[name], exp.imus[name]
        assert np.max(np.abs(np.abs(np.sum(a.orientation * b.orientation, axis=1)) - 1)) < 1e-12
        assert_allclose(a.specific_force, b.specific_force, atol=1e-8)
    assert_allclose(imported.collective_angle, exp.collective_angle, atol=1e-10)
    # the mechanism is rebuilt from the file's body model, as the CLI does; no placeholder law
    assert "[law]" not in imported.scenario
    with pytest.raises(ScenarioError, match="law"):
        parse_scenario(imported.scenario)
    body = parse_body_model(imported.scenario)
    g = exp.truth.gravity
    direct_mech = s.model.build_mechanism()
    direct = identify_power_balance(direct_mech, reconstruct(direct_mech, exp, gravity=g), "lvi", g)
    mech = body.build_mechanism()
    result = identify_power_balance(mech, reconstruct(mech, imported, MEASURED, gravity=g), "lvi", g)
    error = 100 * (result.law.values - direct.law.values) / direct.law.values
    assert np.max(np.abs(error)) < 2.0


def test_integrated_positions_are_bounded_and_documented_as_approximate(table5_files):
    _, exp, meta = table5_files
    imported = import_experiment(meta)
    assert imported.seat_position[0] == pytest.approx(np.zeros(3))
    # the seat stroke is 2.3 mm; double integration with a 0.2 Hz high-pass: within 0.5 mm
    assert np.max(np.abs(imported.seat_position - exp.seat_position)) < 5e-4


def test_integrate_position_recovers_a_sine():
    t = np.arange(0, 20, 0.005)
    x = 0.01 * np.sin(2 * np.pi * 2.0 * t)[:, None] * np.ones(3)
    acc = -(2 * np.pi * 2.0) ** 2 * x
    est = integrate_position(acc, 200.0, 0.2)
    mid = slice(800, -800)
    assert np.max(np.abs(est[mid] - x[mid])) < 1e-4


def test_global_to_world_maps_forward_and_up():
    # cockpit facing east, Xsens ENU: east is forward, north is left, up is up
    R = global_to_world("ENU", 90.0)
    assert_allclose(R @ [1, 0, 0], [1, 0, 0], atol=1e-12)
    assert_allclose(R @ [0, 1, 0], [0, 1, 0], atol=1e-12)
    assert_allclose(global_to_world("NED", 0.0) @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    assert_allclose(global_to_world("NWU", 0.0), np.eye(3))


# ------------------------------------------------------------------ static alignment

@pytest.fixture(scope="module")
def static_record():
    """Three seconds at rest in the initial configuration, gravity on, sensor noise."""
    s = load_preset("table6")
    mech = s.model.build_mechanism()
    ids = add_imu_frames(mech, s.model.mounts)
    data = mech.model.createData()
    pin.forwardKinematics(mech.model, data, mech.q0())
    pin.updateFramePlacements(mech.model, data)
    rng = np.random.default_rng(3)
    n = 300
    time = np.arange(n) / 100.0
    imus = {}
    from pilotdyn.model.sensors import ImuChannels
    for m in s.model.mounts:
        R = data.oMf[ids[m.name]].rotation
        f = R.T @ np.array([0.0, 0.0, STANDARD_GRAVITY])
        noisy = Rotation.from_rotvec(rng.normal(0, 2e-3, (n, 3))) * Rotation.from_matrix(R)
        q = noisy.as_quat()[:, [3, 0, 1, 2]]
        imus[m.name] = ImuChannels(np.zeros((n, 3)), q, f + rng.normal(0, 0.02, (n, 3)),
                                   rng.normal(0, 0.005, (n, 3)))
    return s, time, imus, rng.normal(0, 0.01, (n, 3)), np.zeros(n) + 0.01


def test_static_interval_recovers_the_mounting(static_record, tmp_path):
    s, time, imus, seat, coll = static_record
    errors = {"upper_arm": [4.0, -3.0, 6.0], "forearm": [-5.0, 2.0, 3.0]}
    meta = write_measured(tmp_path, time, imus, seat, coll, s.model.mounts, gravity=STANDARD_GRAVITY,
                          rotation_error_deg=errors, static="auto", mounting="static")
    exp, report = import_with_report(meta)
    assert report.static_interval is not None and report.static_interval[1] > 2.5
    for m_true, m in zip(s.model.mounts, exp.mounts):
        a = report.alignment[m.name]
        miss = Rotation.from_matrix(m_true.rotation_matrix.T @ m.rotation_matrix).magnitude()
        assert np.degrees(miss) < 0.05
        assert a["method"] == "static" and a["change_deg"] > 3.0
        assert 0 < a["uncertainty_deg"] < 0.5
        assert a["tilt_disagreement_deg"] < 0.5
    # the collective zero is the static interval's mean
    assert abs(np.mean(exp.collective_angle)) < 1e-12
    # the file's scenario carries the mounting used
    body = parse_body_model(exp.scenario)
    assert_allclose(body.mounts[0].rotation, exp.mounts[0].rotation, atol=1e-9)


def test_heading_estimate_absorbs_only_a_common_yaw(static_record, tmp_path):
    s, time, imus, seat, coll = static_record
    exp, report = import_with_report(write_measured(
        tmp_path, time, imus, seat, coll, s.model.mounts, gravity=STANDARD_GRAVITY, heading='"estimate"',
        static="auto", mounting="static"))
    assert report.heading_estimated
    assert report.heading_deg == pytest.approx(HEADING, abs=0.05)


# ------------------------------------------------------------------ CLI and bad files

def _run_cli(argv):
    """The command run in process, its errors raised (pilotdyn.cli.main would print them)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_import_writes_a_readable_experiment(table5_files, tmp_path):
    _, exp, meta = table5_files
    out = tmp_path / "exp.h5"
    assert _run_cli(["import", str(meta), "-o", str(out), "--report", str(tmp_path / "r.json")]) == 0
    back = read_experiment(out)
    assert back.source == "xsens" and back.time.size == exp.time.size
    assert json.loads((tmp_path / "r.json").read_text())["global_frame"] == "ENU"


def _copy_case(table5_files, tmp_path):
    _, _, meta = table5_files
    for p in meta.parent.iterdir():
        (tmp_path / p.name).write_bytes(p.read_bytes())
    return tmp_path / "meta.toml"


def _edit(path, old, new, count=1):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, count))


@pytest.mark.parametrize("case, match", [
    ("csv_truncated", r"cockpit.csv' line 9 has 3 fields, fewer than the 5"),
    ("csv_column_missing", r"cockpit.csv' has no column 'collective_angle'"),
    ("csv_text", r"cockpit.csv' line 5, column seat_acc_z: 'abc' is not a number"),
    ("csv_no_unit", r"column collective_angle has no unit"),
    ("xsens_truncated", r"upper_arm.txt' line 20 has"),
    ("long_gap", r"cockpit.csv' line 1\d\d: .* s of data are missing"),
    ("unknown_field", r"unknown field 'sensors.forearm.mass' \(known: file, segment"),
    ("no_overlap", r"do not overlap in time"),
])
def test_bad_files_give_one_line_naming_file_and_line(table5_files, tmp_path, case, match):
    meta = _copy_case(table5_files, tmp_path)
    csv = tmp_path / "cockpit.csv"
    lines = csv.read_text().splitlines()
    if case == "csv_truncated":
        lines[8] = ",".join(lines[8].split(",")[:3])
    elif case == "csv_column_missing":
        lines = [",".join(ln.split(",")[:4]) for ln in lines]
    elif case == "csv_text":
        f = lines[4].split(",")
        f[3] = "abc"
        lines[4] = ",".join(f)
    elif case == "csv_no_unit":
        lines[1] = lines[1].replace("collective_angle [deg]", "collective_angle")
    elif case == "long_gap":
        del lines[100:140]
    csv.write_text("\n".join(lines) + "\n")
    if case == "xsens_truncated":
        xl = (tmp_path / "upper_arm.txt").read_text().splitlines()
        xl[19] = "\t".join(xl[19].split("\t")[:5])
        (tmp_path / "upper_arm.txt").write_text("\n".join(xl) + "\n")
    elif case == "unknown_field":
        _edit(meta, 'file = "forearm.txt"', 'file = "forearm.txt"\nmass = 2.0')
    elif case == "no_overlap":
        _edit(meta, "[seat]\n", "[seat]\ntime_offset = 100.0\n")
    out = tmp_path / "exp.h5"
    with pytest.raises(PilotdynError, match=match) as info:
        _run_cli(["import", str(meta), "-o", str(out)])
    assert "\n" not in str(info.value)
    assert not out.exists() and not list(tmp_path.glob(".exp.h5*"))


def test_short_gap_is_interpolated_and_flagged(table5_files, tmp_path):
    meta = _copy_case(table5_files, tmp_path)
    csv = tmp_path / "cockpit.csv"
    lines = csv.read_text().splitlines()
    del lines[100:104]          # 4 samples = 20 ms < max_gap = 50 ms
    csv.write_text("\n".join(lines) + "\n")
    _, report = import_with_report(meta)
    assert report.interpolated.sum() == 4
    assert len(report.devices["seat"]["gaps"]) == 1


def test_xsens_without_time_reference_is_an_error(table5_files, tmp_path):
    s, exp, meta = table5_files
    meta = _copy_case(table5_files, tmp_path)
    ch = exp.imus["forearm"]
    # neither SampleTimeFine nor an update rate: the counter alone cannot be put on the clock
    write_xsens(tmp_path / "forearm.txt", {"specific_force": ch.specific_force,
                                           "angular_velocity": ch.angular_velocity,
                                           "orientation": ch.orientation}, coordinate_system="ENU")
    with pytest.raises(XsensFormatError, match=r"forearm.txt' has no time reference .* "
                                               r"sensors.forearm.update_rate_hz"):
        import_experiment(meta)
    # with the rate given in the metadata it imports
    _edit(meta, 'file = "forearm.txt"', 'file = "forearm.txt"\nupdate_rate_hz = 200.0')
    assert import_experiment(meta).time.size == exp.time.size


def test_read_cockpit_csv_converts_units(tmp_path):
    p = tmp_path / "c.csv"
    p.write_text("time [ms];seat_acc_z [g];collective_angle [deg]\n0;1;90\n10;;180\n")
    t, v, lines = read_cockpit_csv(p, {"seat_acc_z": "acceleration", "collective_angle": "angle"})
    assert_allclose(t, [0.0, 0.01])
    assert v["seat_acc_z"][0] == pytest.approx(STANDARD_GRAVITY) and np.isnan(v["seat_acc_z"][1])
    assert_allclose(v["collective_angle"], [np.pi / 2, np.pi])
    assert lines.tolist() == [2, 3]


def test_metadata_errors_name_the_field(table5_files, tmp_path):
    meta = _copy_case(table5_files, tmp_path)
    _edit(meta, 'heading_deg = 30.0', 'heading_deg = "north"')
    with pytest.raises(MetadataError, match=r'field frame.heading_deg must be "estimate" or a finite number'):
        import_experiment(meta)
    meta.write_text(meta.read_text().replace('heading_deg = "north"', 'heading_deg = "estimate"'))
    with pytest.raises(MetadataError, match=r"needs a static interval"):
        import_experiment(meta)
    _edit(meta, "[seat]\n", "[seat]\naxes = [\"x\", \"x\", \"z\"]\n")
    with pytest.raises(MetadataError, match=r"field seat.axes must be 3 distinct"):
        import_experiment(meta)


# ------------------------------------------------------------------ issue 17: bugs and checks

def test_collective_zero_auto_is_accepted(table5_files, tmp_path):
    _, exp, _ = table5_files
    meta = _copy_case(table5_files, tmp_path)
    _edit(meta, '[collective]\nfile = "cockpit.csv"\n', '[collective]\nfile = "cockpit.csv"\nzero = "auto"\n')
    imported, report = import_with_report(meta)
    # no static interval in this record: "auto" subtracts nothing, and says so
    assert_allclose(imported.collective_angle, exp.collective_angle, atol=1e-10)
    assert any("collective zero" in n for n in report.notes)


def test_collective_zero_auto_is_the_static_mean(static_record, tmp_path):
    s, time, imus, seat, coll = static_record
    meta = write_measured(tmp_path, time, imus, seat, coll + 0.2, s.model.mounts, gravity=STANDARD_GRAVITY,
                          static="auto", mounting="static")
    _edit(meta, '[collective]\nfile = "cockpit.csv"\n', '[collective]\nfile = "cockpit.csv"\nzero = "auto"\n')
    exp, report = import_with_report(meta)
    assert abs(np.mean(exp.collective_angle)) < 1e-12
    assert any("collective zero" in n and "static" in n for n in report.notes)


def test_nan_gap_is_reported_at_the_first_line_after_it(table5_files, tmp_path):
    meta = _copy_case(table5_files, tmp_path)
    path = tmp_path / "upper_arm.txt"
    lines = path.read_text().splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.startswith("PacketCounter")) + 50
    for i in range(first, first + 20):       # 20 NaN rows = 0.1 s at 200 Hz > max_gap
        f = lines[i].split("\t")
        f[2] = "NaN"
        lines[i] = "\t".join(f)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(PilotdynError, match=rf"upper_arm.txt' line {first + 21}: 0.1 s of data"):
        import_experiment(meta)


def test_declared_rate_contradicted_by_the_other_sensor(table5_files, tmp_path):
    _, exp, _ = table5_files
    meta = _copy_case(table5_files, tmp_path)
    ch = exp.imus["forearm"]
    # a 200 Hz record without SampleTimeFine, declared 400 Hz: half as long as the other file
    write_xsens(tmp_path / "forearm.txt", {"specific_force": ch.specific_force,
                                           "angular_velocity": ch.angular_velocity,
                                           "orientation": ch.orientation}, coordinate_system="ENU")
    _edit(meta, 'file = "forearm.txt"', 'file = "forearm.txt"\nupdate_rate_hz = 400.0')
    with pytest.raises(PilotdynError) as info:
        import_experiment(meta)
    msg = str(info.value)
    assert "forearm.txt' spans 3.00" in msg and "upper_arm.txt' spans 6.00" in msg
    assert "PacketCounter at the declared 400 Hz" in msg and "200 Hz would make" in msg


def test_orientation_only_export_says_what_the_method_lacks(table5_files, tmp_path):
    _, exp, _ = table5_files
    meta = _copy_case(table5_files, tmp_path)
    write_xsens(tmp_path / "forearm.txt", {"time": exp.time, "orientation": exp.imus["forearm"].orientation},
                update_rate_hz=200.0, coordinate_system="ENU")
    with pytest.raises(XsensFormatError, match=r"forearm.txt' \(sensor forearm\) has no Acc_X..Z and no "
                                               r"Gyr_X..Z: the method needs Acc_X..Z for the static"):
        import_experiment(meta)
