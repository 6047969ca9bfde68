"""The compiled closed-chain dynamics (pilotdyn.model.compiled) against Pinocchio, and simulate's
two engines against each other."""

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from conftest import short
from numpy.testing import assert_allclose

from pilotdyn.errors import ConfigurationError, SimulationError
from pilotdyn.model import compiled
from pilotdyn.model.dynamics import gravity_vector, imposed_law
from pilotdyn.model.kinematics import closure_residuals
from pilotdyn.model.laws import JointLaw, parameter_layout
from pilotdyn.simulation.experiment import simulate

PRESETS = ("table6", "table12-xyz")


def _pinocchio_acceleration(mech, q, v, tau, gravity):
    """Pinocchio's constraintDynamics with the settings of pilotdyn's Dynamics."""
    data, cmodels, cdatas = mech.new_workspace()
    saved = mech.model.gravity.linear.copy()
    try:
        mech.model.gravity.linear = gravity
        return pin.constraintDynamics(mech.model, data, q, v, tau, cmodels, cdatas,
                                      pin.ProximalSettings(1e-12, 1e-10, 3)).copy()
    finally:
        mech.model.gravity.linear = saved


def _states(mech, rng, n, off_manifold=0.3):
    q = mech.q0() + off_manifold * rng.standard_normal((n, mech.nq))
    v = 2.0 * rng.standard_normal((n, mech.nq))
    tau = 5.0 * rng.standard_normal((n, mech.nq))
    g = gravity_vector(True) - 5.0 * rng.standard_normal((n, 3))       # g - a_seat
    return q, v, tau, g


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("baumgarte", [(0.0, 0.0), (400.0, 40.0)])
def test_acceleration_matches_pinocchio_constraint_dynamics(preset, baumgarte):
    """Random states (off and on the closure), torques and seat accelerations, with and without
    Baumgarte gains: q̈ within 1e-10 of the largest |q̈| (measured: about 1e-12)."""
    mech = short(preset).model.build_mechanism(baumgarte=baumgarte)
    cm = compiled.compiled_model(mech)
    assert_allclose(cm.baumgarte, baumgarte)
    rng = np.random.default_rng(3)
    q, v, tau, g = _states(mech, rng, 25)
    q[:5] = [mech.project(qi)[0] for qi in q[:5]]          # a few on the manifold
    worst = 0.0
    for qi, vi, ti, gi in zip(q, v, tau, g):
        ref = _pinocchio_acceleration(mech, qi, vi, ti, gi)
        got = compiled.constrained_acceleration(cm, qi, vi, ti, gi)
        worst = max(worst, np.max(np.abs(got - ref)) / np.max(np.abs(ref)))
    print(f"{preset}, Baumgarte {baumgarte}: largest |q̈ - q̈_pinocchio| / max |q̈| = {worst:.1e}")
    assert worst < 1e-10


def test_acceleration_holds_the_equilibrium_and_depends_on_gravity_only_through_g_minus_a():
    """At q0 at rest under the equilibrium preload the arm does not move (q̈ = 0 to round-off);
    a seat acceleration equal to gravity is weightlessness (q̈ from the preload alone)."""
    s = short("table6")
    mech = s.model.build_mechanism()
    cm = compiled.compiled_model(mech)
    g = gravity_vector(True)
    law = imposed_law(mech, s.test.law, g)
    tau = np.zeros(mech.nq)
    tau[:6] = -np.asarray(law.preload)
    a = compiled.constrained_acceleration(cm, mech.q0(), np.zeros(mech.nq), tau, g)
    assert np.max(np.abs(a)) < 1e-11
    free = compiled.constrained_acceleration(cm, mech.q0(), np.zeros(mech.nq), tau, np.zeros(3))
    assert np.max(np.abs(free)) > 1.0
    assert_allclose(free, _pinocchio_acceleration(mech, mech.q0(), np.zeros(mech.nq), tau, np.zeros(3)),
                    rtol=0, atol=1e-10 * np.max(np.abs(free)))


@pytest.mark.parametrize("preset", PRESETS)
def test_closure_residual_and_jacobian_match_the_mechanism(preset):
    mech = short(preset).model.build_mechanism()
    cm = compiled.compiled_model(mech)
    rng = np.random.default_rng(4)
    for q in mech.q0() + 0.3 * rng.standard_normal((10, mech.nq)):
        r, J = compiled.closure(cm, q)
        assert np.max(np.abs(r)) > 1e-3
        assert_allclose(r, mech.closure_residual(q), rtol=0, atol=1e-14)
        assert_allclose(J, mech.closure_jacobian(q), rtol=0, atol=1e-14)


@pytest.mark.parametrize("drift", [1e-10, 1e-6])
def test_restore_step_matches_the_mechanism(drift):
    """A state drifted off the closure by 1e-10 (one Gauss-Newton step) or 1e-6 (past the 1e-9
    fallback: Gauss-Newton to the tolerance): the same q and v as Mechanism.restore_step."""
    mech = short("table6").model.build_mechanism()
    cm = compiled.compiled_model(mech)
    data, cdata = mech.model.createData(), mech.constraint.createData()
    rng = np.random.default_rng(5)
    for _ in range(5):
        q0, _ = mech.project(0.2 * rng.standard_normal(mech.nq))[:2]
        q = q0 + drift * rng.standard_normal(mech.nq)
        v = rng.standard_normal(mech.nq)
        q_ref, v_ref = q.copy(), v.copy()
        r_ref = mech.restore_step(q_ref, v_ref, data, cdata, 1e-14)
        r = compiled.restore_step(cm, q, v, 1e-14)
        assert_allclose(r, r_ref, rtol=0, atol=1e-15)
        assert_allclose(q, q_ref, rtol=0, atol=1e-14)
        assert_allclose(v, v_ref, rtol=0, atol=1e-13)
        rr, J = compiled.closure(cm, q)
        assert np.max(np.abs(rr)) < 1e-14 and np.max(np.abs(J @ v)) < 1e-13


@pytest.mark.parametrize("preset", PRESETS)
def test_simulate_compiled_agrees_with_pinocchio(preset):
    """The whole virtual experiment by both engines: coordinates within integration round-off
    (measured on 2 s: q 1e-15 rad, q̈ 1e-12 rad/s^2 of about 10), closure kept to 1e-14."""
    s = short(preset, duration=2.0)
    mech = s.model.build_mechanism()
    t = s.test

    def run(engine):
        return simulate(mech, t.law, t.excitation, s.model.mounts, duration=t.duration,
                        sample_rate=t.sample_rate, substeps=t.substeps, gravity=t.gravity,
                        progress=False, engine=engine)

    fast, ref = run("compiled"), run("pinocchio")
    assert_allclose(fast.truth.q, ref.truth.q, rtol=0, atol=1e-12)
    assert_allclose(fast.truth.v, ref.truth.v, rtol=0, atol=1e-11)
    assert_allclose(fast.truth.a, ref.truth.a, rtol=0, atol=1e-9 * np.abs(ref.truth.a).max())
    assert np.abs(ref.truth.q[:, :6]).max() > 1e-3                 # it moved
    for name in ref.imus:
        assert_allclose(fast.imus[name].angular_velocity, ref.imus[name].angular_velocity, rtol=0, atol=1e-10)
    # the violation the compiled loop reports is the one of its stored samples
    phi = closure_residuals(mech, fast.truth.q)
    assert max(fast.truth.closure_violation) < 1e-14
    assert_allclose(fast.truth.closure_violation[0], np.linalg.norm(phi[:, :3], axis=1).max(), atol=1e-15)
    assert_allclose(fast.truth.closure_violation[1], np.linalg.norm(phi[:, 3:], axis=1).max(), atol=1e-15)


def test_engine_choice_and_fallback():
    """auto: compiled for a linear law on a supported arm, Pinocchio for a nonlinear law (its
    torque is Python); 'compiled' refuses what it cannot run; a bad engine name is an error."""
    s = short("table6", duration=0.5)
    mech = s.model.build_mechanism()
    t = s.test
    assert compiled.unsupported_reason(mech) is None
    kw = dict(duration=t.duration, sample_rate=t.sample_rate, gravity=t.gravity, progress=False)
    params, _ = parameter_layout("cubic")
    values = np.array([{"k": 100.0, "k3": 1e3, "r": 1.0}.get(p.name, 0.0) for p in params])
    cubic = JointLaw("cubic", values)
    assert not cubic.is_linear
    with pytest.raises(SimulationError, match="not linear"):
        simulate(mech, cubic, t.excitation, s.model.mounts, engine="compiled", **kw)
    auto = simulate(mech, cubic, t.excitation, s.model.mounts, **kw)
    ref = simulate(mech, cubic, t.excitation, s.model.mounts, engine="pinocchio", **kw)
    assert np.array_equal(auto.truth.q, ref.truth.q)                 # the same path, bit for bit
    with pytest.raises(SimulationError, match="engine must be"):
        simulate(mech, t.law, t.excitation, s.model.mounts, engine="fast", **kw)


def test_unsupported_mechanism_is_named():
    mech = short("table6").model.build_mechanism()
    model = pin.Model(mech.model)
    model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "slider")
    other = replace(mech, model=model)
    assert "slider" in compiled.unsupported_reason(other)
    with pytest.raises(ConfigurationError, match="slider"):
        compiled.compiled_model(other)


def test_divergence_is_reported_with_its_time():
    """An unstable law (negative stiffness) stops the compiled loop with the time of the sample
    where the arm left (a joint past 10 rad); the Pinocchio path stops with an error too."""
    s = short("table6", duration=4.0)
    mech = s.model.build_mechanism()
    t = s.test
    values = np.array(t.law.values, dtype=float)
    values[[i for i, p in enumerate(t.law.parameters) if p.name == "k"]] = -200.0
    bad = JointLaw(t.law.kind, values)
    kw = dict(duration=t.duration, sample_rate=t.sample_rate, substeps=2, gravity=np.zeros(3),
              progress=False)
    with pytest.raises(SimulationError, match=r"diverged at t = \d"):
        simulate(mech, bad, t.excitation, s.model.mounts, engine="compiled", **kw)
    with pytest.raises((SimulationError, ConfigurationError)):
        simulate(mech, bad, t.excitation, s.model.mounts, engine="pinocchio", **kw)


def test_kernels_compile_without_a_writable_cache(monkeypatch):
    """When numba finds no writable cache directory (its RuntimeError at decoration), the
    kernels are compiled in the process instead; a fresh process with a NUMBA_CACHE_DIR that
    cannot be created still runs them."""
    import subprocess
    import sys

    import numba

    calls = []
    real = numba.njit

    def njit(*args, **kw):
        calls.append(kw.get("cache", False))
        if kw.get("cache"):
            raise RuntimeError("cannot cache function: no locator available")
        return real(*args, **kw)

    monkeypatch.setattr(numba, "njit", njit)

    def twice(x):
        return 2.0 * x

    assert compiled.jit(twice)(1.5) == 3.0 and calls[:2] == [True, False]
    code = ("import numpy as np; from pilotdyn.model import compiled as c; "
            "from pilotdyn.io.scenario import load_preset; "
            "m = load_preset('table6').model.build_mechanism(); "
            "print(c.closure(c.compiled_model(m), m.q0())[0].max())")
    env = {**__import__("os").environ, "NUMBA_CACHE_DIR": "/proc/no-such-dir/numba"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert abs(float(out.stdout.split()[-1])) < 1e-12
