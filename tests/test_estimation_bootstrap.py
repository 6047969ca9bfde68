"""The chain bootstrap's pieces (estimation/bootstrap.py) against independent references."""

import numpy as np
from scipy.stats import t as student_t

from pilotdyn.estimation.bootstrap import FLOOR_SHARE, Bootstrap, physical_law, with_chain
from pilotdyn.estimation.identification import Identification
from pilotdyn.estimation.impedance import Impedance, impedance_of_law
from pilotdyn.io.scenario import load_preset
from pilotdyn.model.dynamics import gravity_vector, imposed_law
from pilotdyn.model.laws import JointLaw


def _boot(truth, est):
    return Bootstrap(truth=np.asarray(truth, float), estimates=np.asarray(est, float),
                     impedance_truth=np.zeros(8), impedance_estimates=np.zeros((len(est), 8)),
                     clock_errors=np.zeros(len(est)), clock_stderr=np.zeros(len(est)),
                     seeds=tuple(range(len(est))))


def test_bootstrap_bias_and_rms_with_the_t_scale():
    b = _boot([1.0, 2.0], [[1.5, 2.0], [0.7, 2.4], [1.3, 1.0]])
    e = np.array([[0.5, 0.0], [-0.3, 0.4], [0.3, -1.0]])
    assert np.allclose(b.bias, e.mean(axis=0))
    scale = student_t.ppf(0.975, 3) / 1.959964
    assert np.allclose(b.stderr, np.sqrt((e**2).mean(axis=0)) * scale)


def test_with_chain_keeps_the_total_at_least_the_bootstrap_and_flags_a_bias():
    law = JointLaw("lvi", np.array([10.0, 1.0, 5.0, 0.5, 2.0, 0.2]))
    n = law.values.size
    res = Identification(law=law, stderr=np.full(n, 0.1), flags=tuple(() for _ in range(n)),
                         residual_rms=0.0, condition_number=1.0, method="m", motion="gyro", n_samples=10)
    est = law.values + np.array([[3.0, 0.0, 0.01, 0, 0, 0], [3.2, 0.0, -0.01, 0, 0, 0]])
    out = with_chain(res, _boot(law.values, est))
    boot_se = _boot(law.values, est).stderr
    assert np.all(out.stderr >= np.maximum(boot_se, 0.1) - 1e-12)
    assert np.allclose(out.stderr, np.maximum(boot_se, 0.1))
    assert "chain_biased" in out.flags[0] and "chain_biased" not in out.flags[2]
    assert "chain_dominated" in out.flags[0]


def test_physical_law_is_positive_and_keeps_the_impedance():
    s = load_preset("table6")
    mech = s.model.build_mechanism()
    g = gravity_vector(True)
    true = JointLaw("lvi", np.array([99.1, 0.991, 3.5, 0.035, 4.0, 0.04]))
    K, R, M = impedance_of_law(mech, imposed_law(mech, true, g), g)
    # a fit that put the stiffness and damping on the wrong joints, some negative
    wrong = JointLaw("lvi", np.array([-7.0, 3.1, -16.0, 3.6, 51.0, -4.9]))
    cov = np.diag(np.array([9.6, 0.3, 9.3, 0.4, 9.1, 0.6]) ** 2)
    plain = physical_law(wrong, cov)
    names = [p.name for p in wrong.parameters]
    for fam in ("k", "r"):
        idx = [i for i, nm in enumerate(names) if nm == fam]
        total = wrong.values[idx].sum()
        floor = FLOOR_SHARE * (total if total > 0 else np.abs(wrong.values[idx]).sum())
        assert np.all(plain.values[idx] >= floor - 1e-12)
    se = np.abs(K) * 0.02 + 0.01
    imp = Impedance(stiffness=K, damping=R, stiffness_stderr=se, damping_stderr=np.abs(R) * 0.02 + 1e-3,
                    static=np.zeros(2), mass=M, collective={"stiffness": 0.0, "damping": 0.0}, residual_rms=np.zeros(2), condition_number=1.0,
                    n_samples=10)
    star = physical_law(wrong, cov, mech, g, imp)
    Ks, Rs, _ = impedance_of_law(mech, imposed_law(mech, star, g), g)
    assert np.all(star.values > 0)
    # the impedance the record determines is kept (within its standard errors)
    assert np.allclose(Ks, K, atol=3 * se.max()) and np.allclose(Rs, R, atol=0.1 * np.abs(R).max())
    assert np.allclose(physical_law(true, cov).values, true.values)     # already physical: unchanged
