"""Reconstruction and power-balance identification on short noise-free runs."""

import json

import numpy as np
import pytest
from conftest import mechanism_of, short
from numpy.testing import assert_allclose

from pilotdyn.cli import main
from pilotdyn.estimation.identification import identify_power_balance
from pilotdyn.estimation.reconstruction import (
    motion_from_truth,
    reconstruct,
    redundant_step,
    solve_redundant,
)
from pilotdyn.simulation.run import run_scenario


@pytest.fixture(scope="module")
def table5_run():
    s = short("table5", duration=8.0)
    exp = run_scenario(s, progress=False)
    mech = mechanism_of(s)
    return s, exp, mech, reconstruct(mech, exp, gravity=exp.truth.gravity)


def test_redundant_step_with_isotropic_springs_is_moore_penrose():
    rng = np.random.default_rng(0)
    G = rng.normal(size=(6, 8))
    err = rng.normal(size=6)
    assert_allclose(redundant_step(G, 3.7 * np.eye(8), err), np.linalg.pinv(G) @ err, rtol=1e-10)
    K = np.diag(rng.uniform(1, 10, 8))
    Ki = np.linalg.inv(K)
    assert_allclose(redundant_step(G, K, err), Ki @ G.T @ np.linalg.solve(G @ Ki @ G.T, err), rtol=1e-10)


def test_solve_redundant_reaches_a_nonlinear_task():
    # planar 3-link arm, tip position (2 equations, 3 joints)
    def task(th):
        c = np.cumsum(th)
        x = np.array([np.cos(c).sum(), np.sin(c).sum()])
        G = np.array([[-np.sin(c[i:]).sum() for i in range(3)], [np.cos(c[i:]).sum() for i in range(3)]])
        return x, G
    th = solve_redundant(task, np.array([0.3, 0.3, 0.3]), np.array([1.5, 1.5]), np.eye(3))
    assert_allclose(task(th)[0], [1.5, 1.5], atol=1e-12)


def test_reconstructed_coordinates_match_the_truth(table5_run):
    _, exp, _, motion = table5_run
    assert np.max(np.abs(motion.q - exp.truth.q)) < 1e-6  # rad


def test_reconstructed_rates_match_the_truth(table5_run):
    _, exp, _, motion = table5_run
    rms = np.sqrt(np.mean(exp.truth.v**2, axis=0))
    assert np.all(np.max(np.abs(motion.v - exp.truth.v), axis=0) < 1e-3 * rms)


def test_reconstructed_accelerations_match_the_truth(table5_run):
    _, exp, _, motion = table5_run
    rms = np.sqrt(np.mean(exp.truth.a**2, axis=0))
    assert np.all(np.max(np.abs(motion.a - exp.truth.a), axis=0) < 1e-3 * rms)


def test_table5_lvi_identified_within_0p1_percent(table5_run):
    s, exp, mech, motion = table5_run
    res = identify_power_balance(mech, motion, "lvi", exp.truth.gravity)
    d = res.to_dict(exp.truth.law)
    errors = [abs(p["error_percent"]) for p in d["parameters"]]
    print("Table 5 errors %:", np.round(errors, 5), "condition", res.condition_number)
    assert max(errors) <= 0.1
    # the accuracy flags stay down (``correlated`` only says what the record can tell apart)
    assert all(not set(p["flags"]) & {"poorly_identifiable", "non_physical"} for p in d["parameters"])
    # from the truth the fit is exact up to the conditioning of the regressor
    exact = identify_power_balance(mech, motion_from_truth(exp), "lvi", exp.truth.gravity)
    assert_allclose(exact.law.values, exp.truth.law.values, rtol=1e-4)


def test_cl1_without_bias_is_flagged_under_gravity(table6_short):
    s, exp = table6_short
    mech = mechanism_of(s)
    motion = reconstruct(mech, exp, gravity=exp.truth.gravity)
    cl1 = identify_power_balance(mech, motion, "lvi", exp.truth.gravity).to_dict(exp.truth.law)
    assert any(p["flags"] for p in cl1["parameters"])  # biased or non-physical, and marked so
    cl2 = identify_power_balance(mech, motion, "lvi-bias", exp.truth.gravity).to_dict(exp.truth.law)
    for p in cl2["parameters"]:
        if p["name"] == "r":
            assert abs(p["error_percent"]) < 1.0


def test_identify_command_writes_result_json(tmp_path):
    exp_path = tmp_path / "e.h5"
    scen = tmp_path / "s.toml"
    import pilotdyn.io.scenario as sc
    text = sc.load_preset("table5").text.replace("duration = 30.0", "duration = 4.0")
    scen.write_text(text)
    assert main(["simulate", str(scen), "-o", str(exp_path)]) == 0
    out = tmp_path / "r.json"
    assert main(["identify", str(exp_path), "--law", "lvi", "-o", str(out)]) == 0
    res = json.loads(out.read_text())
    assert {"law", "method", "motion", "residual_rms", "condition_number", "parameters"} <= set(res)
    p = res["parameters"][0]
    assert {"joint", "coordinate", "name", "unit", "value", "stderr", "flags", "imposed", "error_percent"} <= set(p)
    bad = tmp_path / "bad.json"
    assert main(["identify", str(tmp_path / "missing.h5"), "--law", "lvi", "-o", str(bad)]) == 2
    assert not bad.exists()


def _identify_short(name, kind, duration=10.0):
    s = short(name, duration=duration)
    exp = run_scenario(s, progress=False)
    mech = mechanism_of(s)
    motion = reconstruct(mech, exp, gravity=exp.truth.gravity)
    res = identify_power_balance(mech, motion, kind, exp.truth.gravity)
    return [p for p in res.to_dict(exp.truth.law)["parameters"] if p["name"] != "m0"], res


def test_table6_cl2_bounds():
    params, res = _identify_short("table6", "lvi-bias")
    print("Table 6 CL2 errors %:", [(p["joint"], p["name"], round(p["error_percent"], 4)) for p in params],
          "condition", f"{res.condition_number:.1e}")
    for p in params:
        assert abs(p["error_percent"]) <= (0.5 if p["name"] == "k" else 1.0), p


@pytest.mark.parametrize("name, kind", [("table9", "lvo"), ("table11", "lvo"), ("table12", "lvo-bias"),
                                        ("table12-xyz", "lvo-bias")])
def test_lvo_cases_within_2_percent_or_honestly_flagged(name, kind):
    params, res = _identify_short(name, kind)
    print(name, [(p["joint"], p["name"], p["coordinate"], round(p["error_percent"], 3), p["flags"])
                 for p in params], f"condition {res.condition_number:.1e}")
    for p in params:
        err = abs(p["error_percent"])
        if err > 2.0:
            assert "poorly_identifiable" in p["flags"], p
            assert 100 * p["stderr"] / abs(p["imposed"]) >= err / 3, p
    if name.endswith("xyz") or name == "table11":
        for p in params:
            if p["joint"] in ("wrist", "elbow") or p["coordinate"] == "z":
                assert abs(p["error_percent"]) <= 2.0, p


@pytest.fixture(scope="module")
def small_experiment(tmp_path_factory):
    import pilotdyn.io.scenario as sc

    d = tmp_path_factory.mktemp("exp")
    scen = d / "s.toml"
    scen.write_text(sc.load_preset("table5").text.replace("duration = 30.0", "duration = 3.0"))
    path = d / "e.h5"
    assert main(["simulate", str(scen), "-o", str(path)]) == 0
    return path


def _corrupt(src, dst, edit):
    import shutil

    import h5py

    shutil.copy(src, dst)
    with h5py.File(dst, "a") as f:
        edit(f)
    return dst


def _set(f, name, value):
    data = f[name][()]
    del f[name]
    f.create_dataset(name, data=value(data))


BAD_FILES = {
    "missing channel": (lambda f: f.__delitem__("imu/upper_arm/angular_velocity"), "imu/upper_arm/angular_velocity"),
    "NaN": (lambda f: _set(f, "seat/acceleration", lambda x: np.where(np.arange(x.shape[0])[:, None] == 7, np.nan, x)),
            "seat/acceleration"),
    "time not increasing": (lambda f: _set(f, "time", lambda t: np.r_[t[:5], t[4], t[6:]]), "time"),
    "wrong shape": (lambda f: _set(f, "collective/angle", lambda x: x[:-1]), "collective/angle"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_identify_bad_file_names_the_channel_and_writes_nothing(case, small_experiment, tmp_path, capsys):
    edit, channel = BAD_FILES[case]
    bad = _corrupt(small_experiment, tmp_path / "bad.h5", edit)
    out = tmp_path / "r.json"
    assert main(["identify", str(bad), "--law", "lvi", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and channel in err and "bad.h5" in err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.h5"]


def test_record_too_short_for_the_law(small_experiment, tmp_path, capsys):

    def cut(f):
        n = 14
        for name in ["time", "seat/position", "seat/acceleration", "collective/angle"] + [
                f"imu/{i}/{c}" for i in ("upper_arm", "forearm")
                for c in ("position", "orientation", "specific_force", "angular_velocity")] + [
                f"truth/{c}" for c in ("q", "v", "a", "seat_velocity")]:
            _set(f, name, lambda x: x[:n])

    bad = _corrupt(small_experiment, tmp_path / "short.h5", cut)
    out = tmp_path / "r.json"
    assert main(["identify", str(bad), "--law", "lvo-bias", "-o", str(out)]) == 2
    assert "too few" in capsys.readouterr().err
    assert not out.exists()


def test_correlation_of_the_estimates(table5_run):
    """The correlation is the regressor's (A^T A)^-1 normalised; heave-only table6 with bias
    cannot tell the elbow's damping from the shoulder's, and says so."""
    from pilotdyn.estimation.identification import (
        CORRELATED,
        identify_equilibrium_preload,
    )
    from pilotdyn.model.laws import JointLaw

    s, exp, mech, motion = table5_run
    res = identify_power_balance(mech, motion, "lvi", exp.truth.gravity)
    keep = motion.time >= motion.time[0] + 1.0
    A = JointLaw("lvi", np.ones(6)).power_regressor(motion.q[keep, :6], motion.v[keep, :6])
    cov = np.linalg.inv(A.T @ A)
    d = np.sqrt(np.diag(cov))
    assert_allclose(res.correlation, cov / np.outer(d, d), atol=1e-6)
    assert_allclose(np.diag(res.correlation), 1.0)

    s6 = short("table6", duration=8.0)
    exp6 = run_scenario(s6, progress=False)
    ident = identify_equilibrium_preload(mechanism_of(s6), motion_from_truth(exp6), "lvi-bias", exp6.truth.gravity)
    labels = [p.label for p in ident.law.parameters]
    e, sh = labels.index("elbow.r"), labels.index("shoulder.r")
    print("elbow r / shoulder r correlation", ident.correlation[e, sh])
    assert ident.correlation[e, sh] <= -CORRELATED
    assert "correlated" in ident.flags[e] and "shoulder.r" in ident.correlated_with(e)
    entry = ident.to_dict()["parameters"][e]
    assert entry["correlated_with"]["shoulder.r"] == pytest.approx(ident.correlation[e, sh])
    # the restricted preloads are never flagged
    assert all("correlated" not in f for p, f in zip(ident.law.parameters, ident.flags) if p.name == "m0")


def test_damping_power_on_the_exact_motion(table5_run):
    """On the truth the dissipated power of the identified law equals the imposed one's and its
    weights are the record means of the rates squared."""
    s, exp, mech, _ = table5_run
    truth = motion_from_truth(exp)
    res = identify_power_balance(mech, truth, "lvi", exp.truth.gravity)
    d = res.to_dict(exp.truth.law)["damping_power"]
    assert_allclose(d["value"], d["imposed"], rtol=1e-8)
    keep = truth.time >= truth.time[0] + 1.0
    v2 = truth.v[keep, :6] ** 2
    # lvi: one r per joint on all its coordinates (law order: shoulder x y z, elbow z, wrist x y)
    per_joint = {"shoulder": v2[:, :3].sum(1).mean(), "elbow": v2[:, 3].mean(), "wrist": v2[:, 4:].sum(1).mean()}
    for p, w in zip(res.law.parameters, res.damping_weights):
        assert_allclose(w, per_joint[p.joint] if p.name == "r" else 0.0, rtol=1e-12)
    assert d["value"] > 0  # dissipated


def test_a_failed_inverse_kinematics_is_a_reconstruction_error():
    """Newton on an unreachable task (gamma = theta_0^2 + 1 = 0): named after the stage."""
    from pilotdyn.errors import ExperimentFileError, ReconstructionError
    from pilotdyn.estimation.reconstruction import solve_redundant

    def task(theta):
        return np.array([theta[0] ** 2 + 1.0]), np.array([[2.0 * theta[0], 0.0]])

    with pytest.raises(ReconstructionError, match="did not converge") as info:
        solve_redundant(task, np.array([0.3, 0.0]), np.array([0.0]), np.eye(2), max_iter=5)
    assert not isinstance(info.value, ExperimentFileError)


def test_stacked_small_solves_match_lapack():
    """The reconstruction's vectorised elimination (partial pivoting) against LAPACK, system by
    system: systems needing no exchange, the same exchange, or each its own; a singular one."""
    from pilotdyn.estimation.reconstruction import _inverse_3x3, _solve_stack

    rng = np.random.default_rng(4)
    B = rng.standard_normal((300, 6, 3))
    base = np.linalg.qr(rng.standard_normal((6, 6)))[0]
    for A in (base + 0.01 * rng.standard_normal((300, 6, 6)),      # nearby systems: one pivot order
              base[[3, 1, 5, 0, 2, 4]][None] + 0.0 * B[:, :, :1],  # every system the same exchanges
              rng.standard_normal((300, 6, 6))):                   # each its own exchanges
        ref = np.linalg.solve(A, B)
        assert np.allclose(_solve_stack(A, B), ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))
    singular = rng.standard_normal((4, 6, 6))
    singular[2, :, 1] = 0.0
    with pytest.raises(np.linalg.LinAlgError):
        _solve_stack(singular, B[:4])
    S = rng.standard_normal((50, 3, 3))
    S = S @ np.swapaxes(S, 1, 2) + 1e-3 * np.eye(3)
    assert np.allclose(_inverse_3x3(S) @ S, np.eye(3), rtol=0, atol=1e-9)
