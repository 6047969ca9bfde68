"""Coverage of reported uncertainties (validation/coverage.py) on synthetic estimates whose
error distribution is known: a calibrated covariance covers 95 %, a wrong one does not."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pilotdyn.validation.coverage import joint_coverage, per_axis_coverage, squared_mahalanobis

N = 4000
# binomial standard deviation of a 95 % coverage over N cases: 0.34 %; 4 sigma tolerance
TOL = 4 * np.sqrt(0.95 * 0.05 / N)


def _draws(seed, n=N):
    # correlated 3-D errors, a different covariance per case (as per sensor and seed)
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, 3, 3)) * np.array([0.2, 0.5, 1.0])
    C = np.einsum("nij,nkj->nik", A, A) + 0.01 * np.eye(3)
    L = np.linalg.cholesky(C)
    e = np.einsum("nij,nj->ni", L, rng.standard_normal((n, 3)))
    return e, C


def test_a_calibrated_covariance_covers_95_percent_per_axis_and_jointly():
    e, C = _draws(0)
    sd = np.sqrt(np.einsum("nii->ni", C))
    pa, jc = per_axis_coverage(e, sd), joint_coverage(e, C)
    assert pa.fraction == pytest.approx(0.95, abs=TOL / np.sqrt(3) * 1.5)
    assert jc.fraction == pytest.approx(0.95, abs=TOL)
    assert jc.bound == pytest.approx(7.8147, abs=1e-3) and pa.bound == pytest.approx(1.95996, abs=1e-4)
    # d^2 is chi-square with 3 degrees of freedom: mean 3, variance 6
    assert jc.statistic.mean() == pytest.approx(3.0, abs=4 * np.sqrt(6.0 / N))
    assert pa.count == 3 * N and jc.count == N


def test_the_magnitude_against_1_96_sigma_is_not_a_3d_bound():
    # the old test: |e| <= 1.96 x the largest principal sigma covers well under 95 % for an
    # isotropic 3-D error even with the right sigma (chi2.cdf(1.96**2, 3) = 0.721)
    rng = np.random.default_rng(1)
    e = rng.standard_normal((N, 3))
    assert np.mean(np.linalg.norm(e, axis=1) <= 1.96) == pytest.approx(0.7209, abs=4 * np.sqrt(0.2 / N))
    assert joint_coverage(e, np.repeat(np.eye(3)[None], N, axis=0)).fraction == pytest.approx(0.95, abs=TOL)


def test_a_too_small_or_misoriented_covariance_is_caught():
    e, C = _draws(2)
    assert joint_coverage(e, 0.5 * C).fraction < 0.85          # sigma too small by sqrt(2)
    # the right variances per axis but the correlation dropped: per axis still 95 %, jointly not
    rng = np.random.default_rng(3)
    R = Rotation.random(random_state=4).as_matrix()
    Cs = R @ np.diag([1e-4, 1e-2, 1.0]) @ R.T
    e2 = rng.multivariate_normal(np.zeros(3), Cs, size=N)
    diag = np.diag(np.diag(Cs))
    assert per_axis_coverage(e2, np.sqrt(np.tile(np.diag(Cs), (N, 1)))).fraction == pytest.approx(0.95, abs=TOL)
    assert joint_coverage(e2, np.repeat(diag[None], N, axis=0)).fraction < 0.9
    assert joint_coverage(e2, np.repeat(Cs[None], N, axis=0)).fraction == pytest.approx(0.95, abs=TOL)


def test_squared_mahalanobis_against_a_hand_value():
    C = np.array([[4.0, 0.0, 0.0], [0.0, 1.0, 0.5], [0.0, 0.5, 1.0]])
    e = np.array([2.0, 1.0, -1.0])
    # C^-1 on the (y, z) block: [[1, -0.5], [-0.5, 1]] / 0.75; e_yz = (1, -1): (1 + 1 + 1) / 0.75 = 4
    assert squared_mahalanobis(e[None], C[None]) == pytest.approx([1.0 + 4.0])
    with pytest.raises(ValueError, match="differ in shape"):
        per_axis_coverage(np.zeros((2, 3)), np.ones((2, 2)))
