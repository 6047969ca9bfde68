"""Joint laws: one object for moments and power regressor (Eqs. 20-23, 27-30)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pilotdyn.errors import ScenarioError
from pilotdyn.model.laws import LAW_KINDS, JointLaw, parameter_layout


@pytest.mark.parametrize("kind", LAW_KINDS)
def test_power_regressor_reproduces_the_law_power(kind):
    rng = np.random.default_rng(1)
    params, _ = parameter_layout(kind)
    law = JointLaw(kind, rng.uniform(0.1, 10.0, len(params)))
    q = rng.normal(size=(50, 6))
    qd = rng.normal(size=(50, 6))
    A = law.power_regressor(q, qd)
    assert A.shape == (50, len(params))
    assert_allclose(A @ law.values, law.joint_power(q, qd), rtol=1e-12)
    assert_allclose(law.joint_power(q, qd), -np.sum(law.moment(q, qd) * qd, axis=1), rtol=1e-12)


def test_lvi_is_isotropic_and_restoring():
    law = JointLaw.from_table("lvi", {"wrist": {"k": 99.1, "r": 0.991}, "elbow": {"k": 3.5, "r": 0.035},
                                      "shoulder": {"k": 4.0, "r": 0.04}})
    assert_allclose(law.stiffness, [4.0, 4.0, 4.0, 3.5, 99.1, 99.1])
    assert_allclose(law.damping, [0.04, 0.04, 0.04, 0.035, 0.991, 0.991])
    # a damper dissipates: the joint power of a pure rate is negative
    assert law.joint_power(np.zeros(6), np.ones(6)) < 0
    assert [p.label for p in law.parameters][:2] == ["wrist.k", "wrist.r"]


def test_preload_and_kind_conversion():
    law = JointLaw("lvi", [1.0, 0.1, 2.0, 0.2, 3.0, 0.3])
    biased = law.with_preload(np.arange(6.0))
    assert biased.kind == "lvi-bias"
    assert_allclose(biased.preload, np.arange(6.0))
    lvo = law.as_kind("lvo")
    assert_allclose(lvo.stiffness, law.stiffness)
    with pytest.raises(ScenarioError):
        biased.as_kind("lvo")


def test_table_errors_name_the_field():
    with pytest.raises(ScenarioError, match="law.elbow.r"):
        JointLaw.from_table("lvi", {"wrist": {"k": 1, "r": 1}, "elbow": {"k": 1}, "shoulder": {"k": 1, "r": 1}})
    with pytest.raises(ScenarioError, match="law.wrist.k.z"):
        JointLaw.from_table("lvo", {"wrist": {"k": {"x": 1, "z": 2}, "r": 1}, "elbow": {"k": 1, "r": 1},
                                    "shoulder": {"k": 1, "r": 1}})


# -- the nonlinear families (issue 14) ---------------------------------------------------------

def _reference_moment(kind, law, q, qd):
    """The moment written from docs/laws.md, independently of JointLaw.moment."""
    c = law.coefficient
    if kind.startswith("lv"):
        m = c("k") * q + c("r") * qd
    elif kind.startswith("cubic"):
        m = c("k") * q + c("k2") * q**2 + c("k3") * q**3 + c("r") * qd
    elif kind.startswith("drag"):
        m = c("k") * q + c("r") * qd + c("r2") * np.abs(qd) * qd
    else:
        th = c("theta")
        m = (c("k_pos") * th * (np.exp(q / th) - 1.0) + c("k_neg") * th * (1.0 - np.exp(-q / th))
             + c("r") * qd)
    return m + c("m0")


def _random_law(kind, rng):
    params, _ = parameter_layout(kind)
    return JointLaw(kind, [rng.uniform(0.05, 0.5) if p.name == "theta" else rng.uniform(0.1, 10.0)
                           for p in params])


@pytest.mark.parametrize("kind", LAW_KINDS)
def test_moment_and_regressor_against_the_documented_equations(kind):
    rng = np.random.default_rng(7)
    law = _random_law(kind, rng)
    q = rng.normal(scale=0.2, size=(40, 6))
    qd = rng.normal(scale=2.0, size=(40, 6))
    m_ref = _reference_moment(kind, law, q, qd)
    assert_allclose(law.moment(q, qd), m_ref, rtol=1e-12, atol=1e-12)
    p_ref = -np.sum(m_ref * qd, axis=1)
    assert_allclose(law.power_regressor(q, qd) @ law.values, p_ref, rtol=1e-11, atol=1e-11)
    out = np.empty(6)
    law.torque_function()(q[3], qd[3], out)
    assert_allclose(out, -m_ref[3], rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("kind", ["exp", "exp-ortho-bias"])
def test_power_jacobian_against_finite_differences(kind):
    rng = np.random.default_rng(3)
    law = _random_law(kind, rng)
    q = rng.normal(scale=0.2, size=(30, 6))
    qd = rng.normal(size=(30, 6))
    J = law.power_jacobian(q, qd)
    for i in range(law.values.size):
        h = 1e-6 * max(1.0, abs(law.values[i]))
        up, dn = law.values.copy(), law.values.copy()
        up[i] += h
        dn[i] -= h
        fd = (JointLaw(kind, up).joint_power(q, qd) - JointLaw(kind, dn).joint_power(q, qd)) / (2 * h)
        assert_allclose(J[:, i], fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max())


def test_nonlinear_laws_linearise_to_their_small_motion_stiffness():
    law = JointLaw.from_table("exp", {j: {"k_pos": 2.0, "k_neg": 3.0, "theta": 0.2, "r": 0.1}
                                      for j in ("wrist", "elbow", "shoulder")})
    assert_allclose(law.stiffness, 5.0)
    q = np.full(6, 1e-7)
    assert_allclose(law.moment(q, np.zeros(6)) / q, 5.0, rtol=1e-5)
    # stiffening towards both ends: the secant stiffness grows with |q|
    for sign in (1.0, -1.0):
        assert law.moment(np.full(6, sign * 0.3), np.zeros(6))[0] / (sign * 0.3) > 5.5


def test_cubic_bias_from_the_scenario_and_kind_conversion():
    from pilotdyn.io.scenario import load_preset, parse_scenario

    text = load_preset("table5").text.replace('kind = "lvi"', 'kind = "cubic-bias"').replace(
        "wrist = { k = 99.1, r = 0.991 }", "wrist = { k = 99.1, k3 = 2.0e5, r = 0.991, m0 = { x = 0.1, y = 0.2 } }").replace(
        "elbow = { k = 3.5, r = 0.035 }", "elbow = { k = 3.5, k3 = 1.0e3, r = 0.035 }").replace(
        "shoulder = { k = 4.0, r = 0.040 }", "shoulder = { k = 4.0, k3 = 0.0, r = 0.040 }")
    law = parse_scenario(text, "test").test.law
    assert law.kind == "cubic-bias"
    assert_allclose(law.coefficient("k3"), [0, 0, 0, 1e3, 2e5, 2e5])
    assert_allclose(law.coefficient("k2"), 0.0)  # left out: zero
    assert_allclose(law.preload, [0, 0, 0, 0, 0.1, 0.2])
    with pytest.raises(ScenarioError, match="law.elbow.k3"):
        parse_scenario(text.replace("k3 = 1.0e3,", ""), "test")
    with pytest.raises(ScenarioError, match="is not a parameter of law lvi"):
        JointLaw.from_table("lvi", {"wrist": {"k": 1, "r": 1, "k3": 1}, "elbow": {"k": 1, "r": 1},
                                    "shoulder": {"k": 1, "r": 1}})
    with pytest.raises(ScenarioError, match="theta = 0.0 must be positive"):
        JointLaw.from_table("exp", {j: {"k_pos": 1, "k_neg": 1, "theta": 0.0, "r": 1}
                                    for j in ("wrist", "elbow", "shoulder")})
    lin = JointLaw("lvi", [1.0, 0.1, 2.0, 0.2, 3.0, 0.3])
    cub = lin.as_kind("cubic-ortho")
    assert_allclose(cub.moment(np.full(6, 0.1), np.ones(6)), lin.moment(np.full(6, 0.1), np.ones(6)))
    with pytest.raises(ScenarioError, match="nonzero k3"):
        law.as_kind("lvi-bias")


@pytest.mark.parametrize("kind", ["cubic-bias", "exp-ortho", "drag-bias"])
def test_the_simulator_applies_the_law_own_torque(kind):
    from pilotdyn.model.dynamics import Dynamics, gravity_vector

    from conftest import mechanism_of, short

    mech = mechanism_of(short("table6"))
    rng = np.random.default_rng(5)
    law = _random_law(kind, rng)
    dyn = Dynamics(mech, law, gravity_vector(True))
    evaluate = dyn.stacked()
    nq = mech.nq
    for _ in range(3):
        q = mech.q0() + np.r_[rng.normal(scale=0.05, size=6), 0.0, 0.0]
        v = np.r_[rng.normal(size=6), 0.0, 0.0]
        a_seat = rng.normal(size=3)
        dyn(q, v, a_seat)
        assert_allclose(dyn.tau[:6], -law.moment(q[:6], v[:6]), rtol=1e-13, atol=1e-14)
        assert np.all(dyn.tau[6:] == 0.0)
        x = np.r_[q, v]
        out = np.empty(nq)
        evaluate(x, x[:nq], x[nq:], out, dyn.g - a_seat)
        assert_allclose(dyn.tau[:6], -law.moment(q[:6], v[:6]), rtol=1e-13, atol=1e-14)
