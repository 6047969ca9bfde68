"""--inertia estimate (issue 11, item 4): the body's inertial factors estimated with the law."""

import json
from dataclasses import replace

import numpy as np
import pytest
from conftest import postures, short

from pilotdyn.cli import main
from pilotdyn.estimation.body_uncertainty import BODY_QUANTITIES, perturbed_mechanism
from pilotdyn.estimation.identification import identify_power_balance
from pilotdyn.estimation.impedance import reduced_forces
from pilotdyn.estimation.inertia import (factor_jacobian, inertial_combinations, inertial_parameters, map_fit,
                                         power_inertia_regressor, reduced_inertia_regressor)
from pilotdyn.estimation.power_balance import joint_power
from pilotdyn.estimation.reconstruction import motion_from_truth
from pilotdyn.estimation.records import identify_records
from pilotdyn.model.model_error import ModelError
from pilotdyn.simulation.run import run_scenario

#: a true body that is not the estimator's: every arm segment's mass, com and inertia off by up to 9 %
TRUE = {"upper_arm": {"mass": 0.93, "com": 1.06, "inertia": 1.08}, "forearm": {"mass": 1.09, "com": 0.95,
        "inertia": 0.94}, "hand": {"mass": 1.05, "com": 0.92, "inertia": 1.07}}


def test_regressors_reproduce_the_nominal_dynamics(table6_short):
    """q̇ . Y pi is the power balance's joint power and N_zᵀ Y pi the projected forces (Pinocchio's
    joint-torque regressor against RNEA, independent code paths)."""
    s, exp = table6_short
    mech = s.model.build_mechanism()
    m = motion_from_truth(exp)
    sl = slice(200, 260)
    q, v, a, sa = m.q[sl], m.v[sl], m.a[sl], m.seat_acceleration[sl]
    g = np.array([0.0, 0.0, -9.80665])
    pi = inertial_parameters(mech)
    pj = joint_power(mech, q, v, a, sa, g)
    assert np.allclose(power_inertia_regressor(mech, q, v, a, sa, g) @ pi, pj, rtol=1e-10, atol=1e-12)
    f = reduced_forces(mech, q, v, a, sa, progress=False)
    assert np.allclose((reduced_inertia_regressor(mech, q, v, a, sa) @ pi).T, f, rtol=1e-10, atol=1e-12)
    # a perturbed body's parameters are linear in its mass factor, and the Jacobian says so
    J = factor_jacobian(mech)
    f1 = np.ones(len(BODY_QUANTITIES))
    f1[3] = 1.1                                                      # forearm mass
    assert np.allclose(inertial_parameters(mech, f1) - pi, 0.1 * J[:, 3], atol=1e-12)
    pert = perturbed_mechanism(mech, {("forearm", "mass"): 1.1})
    assert np.allclose(inertial_parameters(pert), inertial_parameters(mech, f1))


def test_combinations_and_posterior_on_a_known_regressor():
    """A linear problem with a known rank: b = A p + C (f - 1) + e, C of rank 2 orthogonal to A.
    The MAP solution, the singular values of the prior-scaled regressor (exactly C's scaled by
    the prior) and the posterior standard errors 1 / sqrt(1 + s²) prior standard deviations
    against the closed form."""
    r = np.random.default_rng(0)
    n, n_law, nb, frac = 200, 3, len(BODY_QUANTITIES), 0.1
    Q = np.linalg.qr(r.normal(size=(n, n_law + 2)))[0]
    A = Q[:, :n_law] * [3.0, 2.0, 1.0]
    V = np.linalg.qr(r.normal(size=(nb, nb)))[0]                   # the factors' combinations
    C = np.outer(Q[:, n_law], V[:, 0]) * 40.0 + np.outer(Q[:, n_law + 1], V[:, 1]) * 5.0
    p_true, f_true = np.array([1.0, -2.0, 0.5]), 1 + 0.05 * r.normal(size=nb)
    b = A @ p_true + C @ (f_true - 1) + 0.01 * r.normal(size=n)
    sigma = 0.01

    def residual(f):                                                 # b(f) = A p: b - C (f - 1)
        return A / sigma, (b - C @ (f - 1.0)) / sigma

    p, f, cov, H, res, _ = map_fit(residual, n_law, frac)
    # closed form: the augmented least squares [A C; 0 I/frac] [p; f-1] = [b; 0]
    M = np.vstack([np.hstack([A, C]) / sigma, np.hstack([np.zeros((nb, n_law)), np.eye(nb) / frac])])
    sol, *_ = np.linalg.lstsq(M, np.r_[b / sigma, np.zeros(nb)], rcond=None)
    assert np.allclose(p, sol[:n_law], atol=1e-8)
    assert np.allclose(f - 1, sol[n_law:], atol=1e-8)
    assert np.allclose(cov, np.linalg.inv(M.T @ M), rtol=1e-6, atol=1e-14)
    Ql = np.linalg.qr(H[:, :n_law])[0]
    Hf = H[:, n_law:]
    c = inertial_combinations((Hf - Ql @ (Ql.T @ Hf)) * frac, frac, BODY_QUANTITIES, f - 1)
    assert np.allclose(c.singular_values[:2], [40.0 * frac / sigma, 5.0 * frac / sigma], rtol=1e-8)
    assert np.allclose(c.singular_values[2:], 0.0, atol=1e-8)
    assert c.determined.sum() == 2
    assert abs(abs(c.directions[0] @ V[:, 0]) - 1) < 1e-8 and abs(abs(c.directions[1] @ V[:, 1]) - 1) < 1e-8
    # posterior sd of each combination (prior units) = the closed form's, the prior's where undetermined
    Cf = np.linalg.inv(M.T @ M)[n_law:, n_law:] / frac**2
    assert np.allclose(c.stderr, np.sqrt(np.diag(c.directions @ Cf @ c.directions.T)), rtol=1e-6)
    assert np.allclose(c.stderr[2:], 1.0)
    assert np.allclose(c.stderr[:2], 1 / np.sqrt(1 + c.singular_values[:2] ** 2))
    # the two determined combinations are recovered within their standard errors
    assert np.all(np.abs(c.directions[:2] @ (f - f_true)) / frac < 4 * c.stderr[:2])
    # a per-factor prior: the closed form again
    prior = np.full(nb, frac)
    prior[-1] = 0.01
    p2, f2, cov2, *_ = map_fit(residual, n_law, prior)
    M2 = np.vstack([M[:n], np.hstack([np.zeros((nb, n_law)), np.diag(1 / prior)])])
    sol2, *_ = np.linalg.lstsq(M2, np.r_[b / sigma, np.zeros(nb)], rcond=None)
    assert np.allclose(f2 - 1, sol2[n_law:], atol=1e-8) and np.allclose(cov2, np.linalg.inv(M2.T @ M2), rtol=1e-6)


def _perturbed(scenario):
    return replace(scenario, model_error=ModelError(factors=TRUE))


def test_power_balance_with_the_inertia_estimated_beats_the_nominal_body():
    """A record simulated with a body off by up to 9 % per quantity (not the estimator's model),
    exact motion, free preload: the nominal body gives errors of hundreds of %, the estimated
    inertia recovers every stiffness and damping, and its intervals cover them."""
    s = _perturbed(short("table6", duration=6.0))
    exp = run_scenario(s, progress=False)
    mech = s.model.build_mechanism()                                # the nominal body
    m = motion_from_truth(exp)
    g = np.asarray(exp.truth.gravity)
    truth = exp.truth.law
    nominal = identify_power_balance(mech, m, "lvi-bias", g)
    est = identify_power_balance(mech, m, "lvi-bias", g, inertia=0.10)
    kr = [i for i, p in enumerate(est.law.parameters) if p.name in ("k", "r")]
    ref = np.array([truth.parameter_value(est.law.parameters[i]) for i in kr])
    err_nom = np.abs(nominal.law.values[kr] - ref) / ref
    err_est = np.abs(est.law.values[kr] - ref) / ref
    assert np.max(err_nom) > 0.5
    assert np.max(err_est) < 0.15, err_est
    assert np.all(np.abs(est.law.values[kr] - ref) < 3 * est.stderr[kr])
    assert est.inertia is not None and est.inertia.combinations.determined.sum() >= 3
    assert np.all(est.stderr_parts["model"] >= 0)


@pytest.mark.slow
def test_records_with_the_inertia_estimated_beat_the_nominal_body():
    """Four postures with the same perturbed body (exact motion, 5 s each): the stack with the
    inertial factors estimated has every k and r within 15 % and half the nominal mean error (nominal: up to 60 %), covered."""
    mechs, motions = [], []
    for s in map(_perturbed, postures("table12-xyz", duration=5.0)):
        exp = run_scenario(s, progress=False)
        mechs.append(s.model.build_mechanism())
        motions.append(motion_from_truth(exp))
    g = np.asarray(exp.truth.gravity)
    truth = exp.truth.law
    # exact motion: the second-order impedance fit (the first-order model's own error is what is left)
    nom = identify_records(mechs, motions, "lvo-bias", g, impedance_order="second")
    est = identify_records(mechs, motions, "lvo-bias", g, inertia=0.10, impedance_order="second")
    ref = np.array([truth.parameter_value(p) for p in est.parameters])
    e_nom = np.abs(nom.values - ref) / ref
    e_est = np.abs(est.values - ref) / ref
    assert np.max(e_nom) > 0.15
    assert np.max(e_est) < 0.15 and np.mean(e_est) < 0.5 * np.mean(e_nom), (e_nom, e_est)
    assert np.mean(np.abs(est.values - ref) <= 1.96 * est.stderr) >= 0.9
    d = est.to_dict()
    assert d["inertia"]["mode"] == "estimate" and any(c["determined"] for c in d["inertia"]["combinations"])


def test_cli_inertia_estimate(tmp_path):
    """identify --inertia estimate: RESULT.json says which combinations are determined, with
    posterior standard errors, and the screen lists them; --body-uncertainty none is refused."""
    text = short("table6", duration=5.0).text.replace("duration = 30.0", "duration = 5.0")
    scen = tmp_path / "s.toml"
    scen.write_text(text + "\n[model_error]\nforearm = { mass = 1.08 }\nupper_arm = { com = 0.94 }\n")
    h5 = tmp_path / "e.h5"
    assert main(["simulate", str(scen), "-o", str(h5)]) == 0
    out = tmp_path / "r.json"
    assert main(["identify", str(h5), "--law", "lvi-bias", "-o", str(out), "--inertia", "estimate"]) == 0
    r = json.loads(out.read_text())
    inert = r["inertia"]
    assert inert["mode"] == "estimate" and len(inert["combinations"]) == len(BODY_QUANTITIES)
    assert all(c["posterior_stderr"] <= c["prior_stderr"] + 1e-12 for c in inert["combinations"])
    assert sum(c["determined"] for c in inert["combinations"]) >= 3
    assert inert["chain"] == "none"                                   # exact channels: the posterior decides
    assert inert["factors"]["forearm.mass"]["stderr"] < 0.10
    assert all("stderr_model" in p for p in r["parameters"])
    assert main(["identify", str(h5), "--law", "lvi-bias", "-o", str(tmp_path / "x.json"), "--inertia", "estimate",
                 "--body-uncertainty", "none"]) != 0
    assert not (tmp_path / "x.json").exists()


def test_impedance_body_model_part_against_finite_differences():
    """The impedance's sensitivity to each inertial factor from the fit's response to the
    inertial regressor equals re-fitting with the factor changed (central differences, the
    estimator re-run whole: its weights and instruments move too)."""
    from pilotdyn.estimation.impedance import identify_impedance
    from pilotdyn.estimation.inertia import impedance_with_body_uncertainty

    s = short("table12-xyz", duration=6.0)
    exp = run_scenario(s, progress=False)
    mech = s.model.build_mechanism()
    m = motion_from_truth(exp)
    imp, cov, S = impedance_with_body_uncertainty(mech, m, 0.10)
    iu = np.triu_indices(2)
    for j in (3, 4, 9):                                          # forearm mass, forearm com, collective mass
        key = BODY_QUANTITIES[j]
        up = identify_impedance(perturbed_mechanism(mech, {key: 1.02}), m)
        dn = identify_impedance(perturbed_mechanism(mech, {key: 0.98}), m)
        fd = (np.r_[up.stiffness[iu], up.damping[iu]] - np.r_[dn.stiffness[iu], dn.damping[iu]]) / 0.04
        scale = np.abs(fd).max()
        assert np.allclose(S[:, j], fd, atol=0.05 * scale), (key, S[:, j], fd)
    assert np.allclose(cov, 0.01 * S @ S.T)


def test_geometry_uncertainty_covers_a_moved_shoulder(tmp_path):
    """A record whose true shoulder centre is 2 cm forward of the model's: with the inertial
    propagation alone the wrist damping's interval misses (docs/model-error.md, item 5); with
    --geometry-uncertainty 0.02,0.01 the shoulder and grip are propagated too and every interval covers."""
    text = short("table6", duration=6.0).text.replace("duration = 30.0", "duration = 6.0")
    scen = tmp_path / "s.toml"
    scen.write_text(text + "\n[model_error]\nshoulder = [0.02, 0.0, 0.0]\n")
    h5 = tmp_path / "e.h5"
    assert main(["simulate", str(scen), "-o", str(h5)]) == 0
    runs = {}
    for tag, extra in (("body", []), ("geometry", ["--geometry-uncertainty", "0.02,0.01"])):
        out = tmp_path / f"{tag}.json"
        assert main(["identify", str(h5), "--law", "lvi-bias", "-o", str(out), *extra]) == 0
        runs[tag] = {f"{p['joint']}.{p['name']}.{p['coordinate']}": p for p in json.loads(out.read_text())["parameters"]}

    def covered(p):
        return abs(p["value"] - p["imposed"]) <= 1.96 * p["stderr"]

    assert not covered(runs["body"]["wrist.r.all"])
    assert all(covered(p) for p in runs["geometry"].values())
    assert all(p["stderr_geometry"] > 0 for p in runs["geometry"].values())
    with pytest.raises(SystemExit) as exc:                           # argparse: one line, exit 2
        main(["identify", str(h5), "--law", "lvi-bias", "-o", str(tmp_path / "x.json"), "--geometry-uncertainty", "0.02"])
    assert exc.value.code == 2
    assert not (tmp_path / "x.json").exists()


def test_combinations_with_the_chain_error():
    """The chain bootstrap's error of a combination is the RMS over the draws of the factor
    errors projected on its direction (prior units), times the t-scale; the total is the larger
    of it and the posterior; a combination is determined only when s >= 1 and the total is at
    most the prior's / sqrt(2); an imported record without the bootstrap determines none."""
    nb, frac = len(BODY_QUANTITIES), 0.1
    r = np.random.default_rng(3)
    V = np.linalg.qr(r.normal(size=(nb, nb)))[0]
    Wf = np.outer(r.normal(size=40), V[:, 0]) * 2.0 + np.outer(r.normal(size=40), V[:, 1]) * 0.5
    Wf += np.outer(r.normal(size=40), V[:, 2]) * 0.05
    c = inertial_combinations(Wf, frac, BODY_QUANTITIES, np.zeros(nb))
    assert c.chain == "none" and c.determined.sum() == 2                 # s of about 12 and 3
    # draws: 0.3 prior sd along the first direction, 2 along the second
    d = c.directions
    errors = np.array([frac * (0.3 * d[0] + 2.0 * d[1] * (-1) ** b) for b in range(4)])
    m = c.with_chain(errors, 1.25)
    assert m.chain == "measured"
    assert np.allclose(m.chain_stderr[:2], [0.3 * 1.25, 2.0 * 1.25]) and np.allclose(m.chain_stderr[2:], 0, atol=1e-12)
    assert np.allclose(m.chain_bias[:2], [0.3, 0.0], atol=1e-12)
    assert np.allclose(m.total_stderr, np.maximum(c.stderr, m.chain_stderr))
    assert m.determined.tolist() == [True] + [False] * (nb - 1)           # the second's chain error exceeds the prior
    assert m.to_dict()["combinations"][1]["stderr"] == m.chain_stderr[1]
    u = c.chain_unmeasured()
    assert not u.determined.any() and u.to_dict()["chain"] == "unmeasured"


def test_imported_record_calls_determined_only_what_it_covers(tmp_path):
    """An imported record (export-measured, realistic sensors) of a body the estimator does not
    have (forearm 8 % heavier, upper-arm centre of mass 6 % nearer the shoulder): the fit's
    posterior alone calls combinations determined that its intervals miss by many standard
    errors (the gyro motion's and the seat acceleration's few-% errors are in the regressor;
    main: -66 +- 3 % against a truth of +2 %). With the chain bootstrap's error each
    combination's interval covers the truth and only those are called determined; without
    the bootstrap none is."""
    text = short("table6", duration=5.0).text.replace("duration = 30.0", "duration = 5.0")
    scen = tmp_path / "s.toml"
    scen.write_text(text + "\n[model_error]\nforearm = { mass = 1.08 }\nupper_arm = { com = 0.94 }\n")
    h5, rig, imported = tmp_path / "e.h5", tmp_path / "set", tmp_path / "m.h5"
    assert main(["simulate", str(scen), "-o", str(h5)]) == 0
    assert main(["export-measured", str(h5), "-o", str(rig), "--seed", "1"]) == 0
    assert main(["import", str(rig / "metadata.toml"), "-o", str(imported)]) == 0
    f_true = np.array([{("forearm", "mass"): 1.08, ("upper_arm", "com"): 0.94}.get(k, 1.0) for k in BODY_QUANTITIES])
    runs = {}
    for b in (0, 3):
        out = tmp_path / f"r{b}.json"
        assert main(["identify", str(imported), "--law", "lvi-bias", "--inertia", "estimate", "--noise-draws", "0",
                     "--no-alignment-uncertainty", "--bootstrap", str(b), "-o", str(out)]) == 0
        runs[b] = json.loads(out.read_text())["inertia"]
    names = runs[3]["quantities"]
    prior = np.array([runs[3]["prior"]["stderr"][n] for n in names])

    def rows(inert):
        for c in inert["combinations"]:
            v = np.array([c["loadings"][n] for n in names])
            yield c, float(v @ ((f_true - 1) / prior))

    # the defect: combinations the fit determines (s >= 1) missed by its posterior intervals
    # (two of them before the gyro motion's accelerations kept their 15-25 Hz content, one since)
    missed = [abs(c["value"] - t) / c["posterior_stderr"] for c, t in rows(runs[3]) if c["singular_value"] >= 1]
    assert len(missed) >= 1 and max(missed) > 5.0, missed
    # with the chain's error: every interval covers, and so every one called determined
    for c, t in rows(runs[3]):
        se = c.get("stderr", c["posterior_stderr"])
        assert abs(c["value"] - t) <= 1.96 * se, (c["value"], t, se)
        assert se >= c["posterior_stderr"] - 1e-12
        assert not c["determined"] or se <= 1 / np.sqrt(2) + 1e-12
    assert runs[3]["chain"] == "measured"
    # without the chain bootstrap an imported record determines none
    assert runs[0]["chain"] == "unmeasured" and not any(c["determined"] for c in runs[0]["combinations"])


def test_noisy_simulated_record_determines_no_combination(tmp_path):
    """A simulated record with noise low on every channel (kinematic reconstruction, no chain
    bootstrap to measure its error): the posterior misses combinations it would call
    determined by many standard errors, so none is called determined."""
    text = short("table6", duration=5.0).text.replace("duration = 30.0", "duration = 5.0")
    scen = tmp_path / "s.toml"
    scen.write_text(text + "\n[model_error]\nforearm = { mass = 1.08 }\nupper_arm = { com = 0.94 }\n")
    h5, out = tmp_path / "e.h5", tmp_path / "r.json"
    assert main(["simulate", str(scen), "-o", str(h5), "--noise", "low", "--noise-channels", "all",
                 "--noise-seed", "1"]) == 0
    assert main(["identify", str(h5), "--law", "lvi-bias", "--inertia", "estimate", "-o", str(out)]) == 0
    inert = json.loads(out.read_text())["inertia"]
    names = inert["quantities"]
    f_true = np.array([{("forearm", "mass"): 1.08, ("upper_arm", "com"): 0.94}.get(k, 1.0) for k in BODY_QUANTITIES])
    prior = np.array([inert["prior"]["stderr"][n] for n in names])
    z = [abs(c["value"] - np.array([c["loadings"][n] for n in names]) @ ((f_true - 1) / prior)) / c["posterior_stderr"]
         for c in inert["combinations"] if c["singular_value"] >= 1]
    assert z and max(z) > 5.0, z
    assert not any(c["determined"] for c in inert["combinations"])
    assert inert["chain"] == "unmeasured"


def test_a_stack_of_noisy_records_determines_no_combination(tmp_path):
    """Several records (the impedance stack) have no chain bootstrap: on reconstructed noisy
    motions none of the inertial combinations is called determined, as for one record."""
    text = short("table6", duration=5.0).text.replace("duration = 30.0", "duration = 5.0")
    scen = tmp_path / "s.toml"
    scen.write_text(text)
    files = []
    for seed in (1, 2):
        h5 = tmp_path / f"e{seed}.h5"
        assert main(["simulate", str(scen), "-o", str(h5), "--noise", "low", "--noise-channels", "all",
                     "--noise-seed", str(seed)]) == 0
        files.append(str(h5))
    out = tmp_path / "r.json"
    assert main(["identify", *files, "--law", "lvi-bias", "--inertia", "estimate", "-o", str(out)]) == 0
    inert = json.loads(out.read_text())["inertia"]
    assert inert["chain"] == "unmeasured"
    assert not any(c["determined"] for c in inert["combinations"])
