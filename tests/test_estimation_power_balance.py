"""Joint power (Eq. 17): the vectorised body-by-body form against Pinocchio's RNEA, sample by sample."""

import numpy as np
import pytest

from pilotdyn.estimation.power_balance import joint_power, joint_power_rnea
from pilotdyn.io.scenario import load_preset
from pilotdyn.model.dynamics import gravity_vector


@pytest.mark.parametrize("preset", ["table6", "table12-xyz"])
def test_joint_power_equals_rates_times_rnea(preset):
    """Arbitrary states (far from a motion of the mechanism, closure not kept), seat accelerations
    and gravity: q̇ . RNEA(q, q̇, q̈; g - a_seat) by Pinocchio per sample is the reference."""
    mech = load_preset(preset).model.build_mechanism()
    rng = np.random.default_rng(7)
    n = 64
    q, v, a = (rng.normal(scale=s, size=(n, 8)) for s in (0.5, 2.0, 20.0))
    seat = rng.normal(scale=5.0, size=(n, 3))
    for g in (gravity_vector(True), np.zeros(3)):
        ref = joint_power_rnea(mech, q, v, a, seat, g)
        assert np.abs(ref).max() > 1.0
        assert joint_power(mech, q, v, a, seat, g) == pytest.approx(ref, rel=0, abs=1e-12 * np.abs(ref).max())


def test_joint_power_of_a_body_at_rest_is_zero_and_linear_in_gravity():
    mech = load_preset("table6").model.build_mechanism()
    rng = np.random.default_rng(3)
    q = rng.normal(scale=0.3, size=(5, 8))
    zero = np.zeros((5, 8))
    seat = rng.normal(size=(5, 3))
    assert np.all(joint_power(mech, q, zero, rng.normal(size=(5, 8)), seat, gravity_vector(True)) == 0.0)
    v = rng.normal(size=(5, 8))
    g = gravity_vector(True)
    p1 = joint_power(mech, q, v, zero, seat, g)
    p2 = joint_power(mech, q, v, zero, seat, 2.0 * g)
    p0 = joint_power(mech, q, v, zero, seat, np.zeros(3))
    assert p2 - p1 == pytest.approx(p1 - p0, rel=1e-12, abs=1e-12)
