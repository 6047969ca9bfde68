"""Pairing of two sets of modes (model.linearization.match_modes).

The reference pairings are known by construction (an estimate is the reference's poles moved
by a small error, then listed in another order) or found by brute force over every
permutation; neither uses the assignment solver under test.
"""

import itertools

import numpy as np
import pytest

from pilotdyn.model.linearization import Mode, match_modes, sort_modes

# two modes 0.5 % apart in frequency, very differently damped (Hz, dimensionless)
NEAR = [Mode(2.00, 0.30), Mode(2.01, 0.05)]
# their estimates with a frequency error of +0.8 % / -0.3 %: sorted, the order swaps
NEAR_ESTIMATE = [Mode(2.016, 0.29), Mode(2.004, 0.051)]


def _distance(a: Mode, b: Mode) -> float:
    """|s_a - s_b| / |s_a| from the poles written out (s = ω(-ζ + j√(1-ζ²)), ω = 2πf)."""
    def s(m):
        w = 2 * np.pi * m.frequency_hz
        return complex(-m.damping_ratio * w, w * np.sqrt(1 - m.damping_ratio ** 2))
    return abs(s(a) - s(b)) / abs(s(a))


def test_pole_inverts_of_pole():
    for s in (-0.3 + 12.0j, 2.0 + 5.0j, -45.5 + 0j, 3.0 + 0j, 0j):
        assert abs(Mode.of_pole(s).pole - s) <= 1e-12 * max(abs(s), 1.0)
    assert Mode.of_pole(complex(-np.inf, 0.0)).pole == complex(-np.inf, 0.0)


def test_near_equal_frequencies_listed_swapped_are_paired_by_pole():
    ref, est = sort_modes(NEAR), sort_modes(NEAR_ESTIMATE)
    assert est[0].frequency_hz < est[1].frequency_hz and est[0].damping_ratio < 0.1   # the swap
    m = match_modes(ref, est)
    assert m.reference == tuple(ref)
    assert [p for p in m.pairs] == [(NEAR[0], NEAR_ESTIMATE[0]), (NEAR[1], NEAR_ESTIMATE[1])]
    assert m.unmatched_reference == () and m.unmatched_estimate == ()
    assert m.distance == pytest.approx([_distance(NEAR[0], NEAR_ESTIMATE[0]),
                                        _distance(NEAR[1], NEAR_ESTIMATE[1])], rel=1e-12)
    err = m.errors()
    assert err[0]["frequency_error_percent"] == pytest.approx(0.8, rel=1e-9)
    assert err[0]["damping_ratio_error_percent"] == pytest.approx(100 * (0.29 - 0.30) / 0.30, rel=1e-9)
    assert err[1]["frequency_error_percent"] == pytest.approx(100 * (2.004 - 2.01) / 2.01, rel=1e-9)
    assert err[1]["damping_ratio_error_percent"] == pytest.approx(2.0, rel=1e-9)


def test_pairing_is_the_least_total_distance_of_all_permutations():
    rng = np.random.default_rng(7)
    for _ in range(30):
        ref = sort_modes(Mode(float(f), float(z)) for f, z in zip(2.0 + 0.05 * rng.random(4), rng.random(4)))
        est = [Mode(m.frequency_hz * (1 + 0.02 * rng.standard_normal()),
                    float(np.clip(m.damping_ratio + 0.02 * rng.standard_normal(), -1, 1))) for m in ref]
        est = sort_modes(est)
        best = min(itertools.permutations(range(4)),
                   key=lambda p: sum(_distance(ref[i], est[j]) for i, j in enumerate(p)))
        assert match_modes(ref, est).index == best


def test_unequal_counts_say_which_modes_are_unmatched():
    ref = [Mode(1.5, 0.05), Mode(7.2, 1.0), Mode(12.8, 0.40)]
    est = [Mode(12.7, 0.41), Mode(1.52, 0.048)]           # the 7.2 Hz real pole not identified
    m = match_modes(ref, est)
    assert m.index == (1, None, 0)
    assert m.unmatched_reference == (1,) and m.unmatched_estimate == ()
    assert m.pairs == ((ref[0], est[1]), (ref[2], est[0]))
    assert m.distance[1] is None and m.errors()[1] == {"frequency_error_percent": None,
                                                        "damping_ratio_error_percent": None}
    # more estimates than references: the spurious one is left over
    m = match_modes(ref[:1], est + [Mode(1.3, 0.9)])
    assert m.index == (1,) and m.unmatched_estimate == (0, 2) and m.unmatched_reference == ()
    # nothing to pair
    assert match_modes(ref, []).unmatched_reference == (0, 1, 2)
    assert match_modes([], est).unmatched_estimate == (0, 1)


def test_tolerance_leaves_far_pairs_unmatched_and_keeps_the_most_pairs():
    ref = [Mode(1.5, 0.05), Mode(12.8, 0.40)]
    est = [Mode(1.51, 0.05), Mode(30.0, 0.02)]
    assert match_modes(ref, est).index == (0, 1)
    m = match_modes(ref, est, tolerance=0.15)
    assert m.index == (0, None) and m.unmatched_reference == (1,) and m.unmatched_estimate == (1,)
    # with a tolerance, two pairs inside it beat one closer pair and one outside: equal
    # damping ratios make the distance |f_ref - f_est| / f_ref exactly
    ref = [Mode(2.0, 0.05), Mode(2.1, 0.05)]
    est = [Mode(1.9, 0.05), Mode(2.0, 0.05)]
    assert match_modes(ref, est).index == (1, 0)           # total 0 + 0.2/2.1 = 0.095
    m = match_modes(ref, est, tolerance=0.06)               # 0.1/2.0 + 0.1/2.1 = 0.098, both <= 0.06
    assert m.index == (0, 1)
    assert m.distance == pytest.approx([0.05, 0.1 / 2.1], rel=1e-12)
    with pytest.raises(ValueError, match="tolerance"):
        match_modes(ref, est, tolerance=-1.0)
