"""Issue 17: a simulated experiment exported as a rig records it, then imported (short round trip)."""

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pilotdyn.cli import main
from pilotdyn.io.importer import import_with_report, read_cockpit_csv
from pilotdyn.io.measured import export_measured, load_imperfections
from pilotdyn.io.scenario import load_preset
from pilotdyn.io.xsens import read_xsens
from pilotdyn.simulation.run import run_scenario


@pytest.fixture(scope="module")
def short_set(tmp_path_factory):
    s = load_preset("table6").with_test(duration=8.0)
    exp = run_scenario(s, progress=False)
    folder = tmp_path_factory.mktemp("rig") / "set"
    out = export_measured(exp, folder, load_imperfections("realistic"), seed=0)
    return exp, out


def test_files_have_the_layout_of_a_real_rig(short_set):
    exp, out = short_set
    imp = load_imperfections("realistic")
    for name, path in out.xsens.items():
        rec = read_xsens(path, update_rate_hz=None)
        assert rec.time_source == "PacketCounter" and rec.update_rate_hz == 100.0
        assert rec.coordinate_system is None and rec.orientation_source == "Mat"
        assert "UTC_Nano" in rec.columns and rec.magnetic_field is not None
        n_expected = int(round((8.0 + imp.static_duration) * 100)) + 1 - imp.dropped_packets
        assert rec.n_samples == n_expected
        steps = np.diff(rec.time)
        assert np.sum(np.isclose(steps, 0.02)) == imp.dropped_packets   # the lost packets are gaps
        # at rest the accelerometer reads g: gravity is on
        assert np.linalg.norm(rec.specific_force[:100].mean(axis=0)) == pytest.approx(9.81, abs=0.05)
    t, v, _ = read_cockpit_csv(out.cockpit, {"seat_acc_z": "acceleration", "collective_angle": "angle"})
    assert np.allclose(np.diff(t), 1e-3)
    levels = np.unique(np.round((np.degrees(v["collective_angle"]) + 30.0) / (60.0 / 4095), 4))
    assert np.allclose(levels, np.round(levels))                          # 12-bit quantised
    text = out.metadata.read_text()
    assert "truth" not in text.split("\n", 2)[2] and 'heading_deg = "estimate"' in text
    truth = json.loads((out.folder / "truth.json").read_text())
    assert abs(truth["clock_offset"]) <= 0.05
    for s in truth["sensors"].values():
        assert s["mounting_error_deg"] <= 20.0 and s["offset_error"] <= 0.03


def test_import_estimates_the_clock_offset_and_the_mounting(short_set):
    _, out = short_set
    exp, report = import_with_report(out.metadata)
    truth = out.truth
    err_ms = 1e3 * (report.clock["applied"] - truth["clock_offset"])
    assert abs(err_ms) < 2.0, report.clock
    assert report.clock["stderr"] < 1e-3
    for name, s in truth["sensors"].items():
        a = report.alignment[name]
        miss = (Rotation.from_rotvec(np.radians(s["rotation_deg"])).inv()
                * Rotation.from_rotvec(np.radians(a["rotation_deg"]))).magnitude()
        assert s["mounting_error_deg"] > 5.0           # the metadata's mounting is far off ...
        assert np.degrees(miss) < 2.0, (name, np.degrees(miss), a)   # ... the estimate is not
        assert a["method"] == "kinematic" and a["uncertainty_deg"] > 0
        # the clock offset's part is in it (the mounting re-estimated with the lag at +-sigma)
        assert 0 < a["uncertainty_clock_deg"] <= a["uncertainty_deg"]
        # the full covariance (sensor axes): symmetric, positive, its largest principal sigma the
        # uncertainty; the true error inside its 99.9 % region (chi2.ppf(0.999, 3) = 16.3)
        C = np.array(a["covariance_deg2"])
        assert np.allclose(C, C.T) and np.all(np.linalg.eigvalsh(C) > 0)
        assert np.sqrt(np.linalg.eigvalsh(C)[-1]) == pytest.approx(a["uncertainty_deg"])
        e = np.degrees((Rotation.from_rotvec(np.radians(s["rotation_deg"])).inv()
                        * Rotation.from_rotvec(np.radians(a["rotation_deg"]))).as_rotvec())
        assert e @ np.linalg.solve(C, e) < 16.3, (name, e, C)
        assert a["covariance_scale"] > 0
        # the gravity pair's tilt (the declared accelerometer bias at rest over g), propagated
        # through the fit: rank 2 (a tilt, nothing about the up axis), of the tilt's size, in C
        Cg = np.array(a["covariance_gravity_deg2"])
        tilt = np.degrees(np.hypot(0.02, 0.002) / 9.80665)
        lam = np.linalg.eigvalsh(Cg)
        assert 0.1 * tilt**2 < lam[-1] < 4.0 * tilt**2 and abs(lam[0]) < 1e-9 * lam[-1]
        assert np.all(np.linalg.eigvalsh(C - Cg) > -1e-12)
    assert report.heading_deg == pytest.approx(truth["heading_deg"], abs=1.5)
    assert report.gyro_bias and exp.source == "xsens"
    # the gyroscope bias's standard error is of the bias over the excitation: the rest mean's
    # white-noise error and the declared instability's drift (MTx: 0.02 deg/s, 60 s) in quadrature
    from pilotdyn.simulation.sensor_errors import DEG, bias_drift_sd

    assert report.gyro_bias_drift_sd > 0
    t0, t1 = report.static_interval
    n = report.n_samples
    want = bias_drift_sd(0.02 * DEG, 60.0, (t0, t1), (t1, n / report.sample_rate))
    assert report.gyro_bias_drift_sd == pytest.approx(want, rel=0.05)
    for name, se in report.gyro_bias_stderr.items():
        white = np.asarray(report.gyro_noise[name]) / np.sqrt(round((t1 - t0) * report.sample_rate))
        assert np.allclose(se, np.hypot(white, report.gyro_bias_drift_sd), rtol=0.05)


def test_cli_export_measured_refuses_to_overwrite(short_set, tmp_path, capsys):
    exp, out = short_set
    from pilotdyn.io.hdf5 import write_experiment

    h5 = tmp_path / "exp.h5"
    write_experiment(h5, exp)
    assert main(["export-measured", str(h5), "-o", str(tmp_path / "a"), "--seed", "1"]) == 0
    before = (tmp_path / "a" / "metadata.toml").read_bytes()
    assert main(["export-measured", str(h5), "-o", str(tmp_path / "a")]) == 2
    assert (tmp_path / "a" / "metadata.toml").read_bytes() == before
    bad = tmp_path / "imp.toml"
    bad.write_text("[imperfections]\ngyro_noise = 1.0\n")
    capsys.readouterr()
    assert main(["export-measured", str(h5), "-o", str(tmp_path / "b"), "--imperfections", str(bad)]) == 2
    assert f"imperfections file '{bad}': unknown field 'gyro_noise' (known: " in capsys.readouterr().err
    bad.write_text("[imperfections]\ndropped_packets = -2\n")
    assert main(["export-measured", str(h5), "-o", str(tmp_path / "b"), "--imperfections", str(bad)]) == 2
    assert f"imperfections file '{bad}': field dropped_packets must be at least 0, got -2" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_inconsistent_record_names_the_likely_cause(short_set, tmp_path, capsys):
    # the simulated record with a forearm mounting 40 deg off what the file says
    exp, _ = short_set
    from pilotdyn.io.hdf5 import write_experiment
    from pilotdyn.model.sensors import ImuMount

    mounts = tuple(ImuMount(m.name, m.segment, m.offset, m.rotation + np.radians([0.0, 40.0, 0.0]))
                   if m.name == "forearm" else m for m in exp.mounts)
    h5 = tmp_path / "bad.h5"
    write_experiment(h5, replace(exp, mounts=mounts))
    assert main(["identify", str(h5), "--law", "lvi-bias", "-o", str(tmp_path / "R.json")]) == 0
    err = capsys.readouterr().err
    assert "sensor orientations miss the mechanism's by" in err and "mounting far from" in err
    # the truth motion is not a reconstruction: nothing to warn about
    assert main(["identify", str(h5), "--law", "lvi-bias", "--motion", "truth",
                 "-o", str(tmp_path / "R2.json")]) == 0
    assert "miss the mechanism" not in capsys.readouterr().err


def test_gyro_smoother_recovers_the_motion_of_an_exact_record(short_set):
    # on exact gyroscopes the linearised rate kinematics hold to second order in the motion
    from pilotdyn.estimation.smoother import gyro_motion
    from pilotdyn.io.scenario import parse_scenario

    exp, _ = short_set
    mech = parse_scenario(exp.scenario).model.build_mechanism()
    motion = gyro_motion(mech, exp)
    mid = slice(200, -200)                      # away from the filters' ends
    # (the coordinate across the collective is held at q0 below 0.05 Hz: compare about the means)
    for name, got, true in (("v", motion.v, exp.truth.v), ("q", motion.q - mech.q0(), exp.truth.q - mech.q0())):
        got, true = got[mid] - got[mid].mean(axis=0), true[mid] - true[mid].mean(axis=0)
        err = np.sqrt(np.mean((got - true) ** 2, axis=0))
        scale = np.sqrt(np.mean(true ** 2, axis=0))
        # q: 5 % on the weakest coordinates (content near the 0.05 Hz hold of the non-collective one)
        assert np.all(err < (0.02 if name == "v" else 0.08) * scale + 1e-7), (name, err / scale)
    assert motion.fit_rms["collective_rate"] < 1e-3


def test_propagation_is_first_order_exact_on_a_linear_pipeline():
    # an independent reference: y = A x, inputs independent with sigma_j -> cov = A diag(s^2) A^T
    from pilotdyn.estimation.uncertainty import Input, propagate

    A = np.array([[1.0, 2.0, 0.0], [0.5, -1.0, 3.0]])
    sig = np.array([0.1, 0.2, 0.05])
    inputs = [Input(f"x{j}", "g" if j else "h", float(s), "1", (j,)) for j, s in enumerate(sig)]
    res = propagate(lambda i, d: A @ np.eye(3)[i.target[0]] * d + 7.0, inputs)
    assert np.allclose(res.covariance, A @ np.diag(sig**2) @ A.T)
    assert np.allclose(res.by_group()["h"], np.abs(A[:, 0]) * sig[0])


def test_alignment_uncertainty_reaches_the_standard_errors(short_set, tmp_path):
    from pilotdyn.estimation.uncertainty import alignment_inputs, perturb_alignment
    from pilotdyn.io.hdf5 import read_experiment, write_experiment

    _, out = short_set
    exp, report = import_with_report(out.metadata)
    h5 = tmp_path / "M.h5"
    write_experiment(h5, exp)
    back = read_experiment(h5)
    # M.h5 keeps each alignment estimate's standard deviation
    assert back.alignment["clock_offset_s"] == pytest.approx(report.clock["stderr"])
    for name, a in report.alignment.items():
        assert a["uncertainty_deg"] > 0
        assert back.alignment["mounting_deg"][name] == pytest.approx(a["uncertainty_deg"])
        assert np.allclose(back.alignment["mounting_covariance_deg2"][name], a["covariance_deg2"])
        assert np.all(np.array(back.alignment["gyro_bias"][name]) > 0)
    inputs = {i.name: i for i in alignment_inputs(back)}
    assert len(inputs) == 13
    # the mounting inputs: the covariance's principal axes (sensor axes), which give it back
    mounting = [i for i in inputs.values() if i.group == "mounting" and i.target[0] == "forearm"]
    assert len(mounting) == 3 and mounting[0].sigma == pytest.approx(report.alignment["forearm"]["uncertainty_deg"])
    C = sum(i.sigma ** 2 * np.outer(i.target[1], i.target[1]) for i in mounting)
    assert np.allclose(C, report.alignment["forearm"]["covariance_deg2"], rtol=1e-9, atol=1e-12)
    # a perturbation moves what it names, by what it says
    i = mounting[1]
    m0 = {m.name: m for m in back.mounts}["forearm"]
    m1 = {m.name: m for m in perturb_alignment(back, i, 1.0).mounts}["forearm"]
    assert np.degrees(Rotation.from_matrix(m0.rotation_matrix.T @ m1.rotation_matrix).as_rotvec()) == \
        pytest.approx(np.array(i.target[1]), abs=1e-9)
    assert i.name.startswith("mounting forearm about (")
    shifted = perturb_alignment(back, inputs["clock offset"], 0.01)
    assert np.allclose(shifted.collective_angle[:-5], back.collective_angle[1:-4])   # one 100 Hz sample
    # the plain command propagates them: stderr = hypot(fit, alignment), intervals widen
    res = tmp_path / "R.json"
    assert main(["identify", str(h5), "--law", "lvi-bias", "--noise-draws", "3", "--bootstrap", "0",
                 "-o", str(res)]) == 0
    r = json.loads(res.read_text())
    assert len(r["alignment_uncertainty"]["inputs"]) == 13 and r["noise_uncertainty"]["draws"] == 3
    for p in r["parameters"]:
        # (and the body model's part, identify --body-uncertainty, issue 11)
        parts = np.array([p["stderr_fit"], p["stderr_alignment"], p["stderr_noise"], p["stderr_model"]])
        assert p["stderr"] == pytest.approx(np.sqrt(np.sum(parts**2)), rel=1e-9)
    ks = [p for p in r["parameters"] if p["name"] in ("k", "r")]
    # measured (seed 0, 30 s): the alignment's share 5-40 % of the fit's standard error
    assert all(p["stderr_alignment"] > 0.05 * p["stderr_fit"] for p in ks)
    assert all(p["stderr_noise"] > 0 and p["stderr"] > p["stderr_fit"] for p in ks)
    # both off: the fit's standard errors as they were
    res0 = tmp_path / "R0.json"
    assert main(["identify", str(h5), "--law", "lvi-bias", "--noise-draws", "0", "--no-alignment-uncertainty",
                 "--bootstrap", "0", "--body-uncertainty", "none", "-o", str(res0)]) == 0
    r0 = json.loads(res0.read_text())
    assert "alignment_uncertainty" not in r0 and "stderr_alignment" not in r0["parameters"][0]
    for p, q in zip(r["parameters"], r0["parameters"]):
        assert q["stderr"] == pytest.approx(p["stderr_fit"], rel=1e-12) and q["value"] == p["value"]
    # the impedance's fit: the noise-weighted one by default on this gyroscope motion (the MTx
    # rig's collective share is near 1), the unweighted one when asked; the law is the same
    assert r0["impedance"]["method"] == "reduced-equations-iv-noise-weighted"
    res1 = tmp_path / "R1.json"
    assert main(["identify", str(h5), "--law", "lvi-bias", "--noise-draws", "0", "--no-alignment-uncertainty",
                 "--bootstrap", "0", "--body-uncertainty", "none", "--impedance-weighting", "none",
                 "-o", str(res1)]) == 0
    r1 = json.loads(res1.read_text())
    assert "noise-weighted" not in r1["impedance"]["method"]
    assert [p["value"] for p in r1["parameters"]] == [p["value"] for p in r0["parameters"]]


def test_chain_bootstrap_reaches_the_standard_errors(short_set, tmp_path):
    # the plain command on an imported record re-runs the chain (simulate, export, import,
    # identify) on the nearest physical law: every k and r's standard error is at least the
    # draws' RMS error, the parts still add in quadrature, the bias is reported
    from pilotdyn.io.hdf5 import write_experiment

    _, out = short_set
    exp, _ = import_with_report(out.metadata)
    assert exp.alignment["sensor_model"]["gyro_noise_density_dps"] == pytest.approx(0.1)  # declared
    h5 = tmp_path / "M.h5"
    write_experiment(h5, exp)
    res = tmp_path / "R.json"
    assert main(["identify", str(h5), "--law", "lvi-bias", "--noise-draws", "0", "--no-alignment-uncertainty",
                 "--bootstrap", "2", "-o", str(res)]) == 0
    r = json.loads(res.read_text())
    boot = r["chain_bootstrap"]
    assert boot["draws"] == 2 and len(boot["parameters"]) == len(r["parameters"])
    for p, b in zip(r["parameters"], boot["parameters"]):
        err = np.array(b["estimates"]) - b["simulated"]
        rms = np.sqrt(np.mean(err**2)) * boot["stderr_scale"]
        assert b["bias"] == pytest.approx(err.mean(), rel=1e-9, abs=1e-15)
        assert p["stderr"] >= rms * (1 - 1e-9)
        parts = [p[k] for k in p if k.startswith("stderr_")]
        assert p["stderr"] == pytest.approx(np.sqrt(np.sum(np.square(parts))), rel=1e-9)
        assert p["bias_corrected"] == pytest.approx(p["value"] - b["bias"])
        if abs(b["bias"]) > np.sqrt(p["stderr"] ** 2 - p["stderr_chain"] ** 2 - p.get("stderr_model", 0) ** 2):
            assert "chain_biased" in p["flags"]
    # the simulated law is physical: every k and r positive
    assert all(b["simulated"] > 0 for b, p in zip(boot["parameters"], r["parameters"]) if p["name"] in "kr")
    imp = r["impedance"]
    assert imp["stiffness_stderr"][0][1] >= imp["chain_bootstrap"]["stderr"][1] * (1 - 1e-9)
    assert "bias_corrected" in imp
    # not on a simulated file
    sim = tmp_path / "sim.h5"
    write_experiment(sim, short_set[0])
    assert main(["identify", str(sim), "--law", "lvi-bias", "--bootstrap", "2", "-o", str(tmp_path / "S.json")]) == 2
    assert not (tmp_path / "S.json").exists()


def test_noise_free_round_trip_finds_the_clock_offset(tmp_path):
    # without any sensor noise the gyroscopes' covariance at rest is the export's rounding:
    # the clock offset came out -12.7 ms on the 30 s table6 record before the noise floor of
    # estimation.calibration._signal_basis (it must be the drawn offset, as on noisy records)
    exp = run_scenario(load_preset("table6").with_test(duration=8.0), progress=False)
    imp = replace(load_imperfections("perfect"), clock_offset=0.05)
    out = export_measured(exp, tmp_path / "set", imp, seed=3)
    _, report = import_with_report(out.metadata)
    assert abs(out.truth["clock_offset"]) > 0.005
    # measured: 0.41 ms with the floor, 12.1 ms without
    assert 1e3 * abs(report.clock["applied"] - out.truth["clock_offset"]) < 1.0, report.clock


def test_a_calibrated_mounting_is_stated_in_the_metadata_and_kept_by_the_import(tmp_path):
    from pilotdyn.simulation.sensor_errors import CALIBRATED_MOUNTING

    exp = run_scenario(load_preset("table6").with_test(duration=3.0), progress=False)
    imp = load_imperfections("calibrated-mounting")
    assert imp == CALIBRATED_MOUNTING and imp.mounting_rotation_deg == 20.0
    out = export_measured(exp, tmp_path / "set", imp, seed=3)
    text = out.metadata.read_text()
    assert 'mounting = "metadata"' in text and "mounting_calibrated = true" in text
    imported, report = import_with_report(out.metadata)
    for name, s in out.truth["sensors"].items():
        assert s["mounting_error_deg"] > 1.0                         # the straps moved it
        assert s["stated_mounting_error_deg"] <= 0.1 + 1e-9 and s["stated_offset_error"] <= 0.00025 + 1e-12
        m = next(m for m in imported.mounts if m.name == name)
        assert np.allclose(np.degrees(m.rotation), s["stated_rotation_deg"], atol=1e-9)
        assert np.allclose(m.offset, s["stated_offset"], atol=1e-12)
        assert report.alignment[name]["method"] == "metadata"
    assert "mounting_deg" not in imported.alignment                    # nothing estimated, nothing to propagate
