"""Calibration of an estimate's uncertainty, measured against a known truth (issue 17).

An uncertainty is calibrated when its intervals cover the truth as often as they claim: a
95 % interval about 95 % of the time over seeds or draws. Two tests, for an estimate ``x``
of a truth ``x0`` with the covariance ``C`` the estimator reports:

* **per axis** -- ``|x_i - x0_i| <= z sigma_i`` with ``sigma_i = sqrt(C_ii)`` and
  ``z = 1.96`` for 95 %; each axis is scored on its own.
* **jointly** -- the squared Mahalanobis distance ``d^2 = (x - x0)^T C^-1 (x - x0)`` against
  ``chi2.ppf(level, dim)``; for a 3-D estimate at 95 % the bound is ``d^2 <= 7.81``
  (``d <= 2.80``), not ``1.96``: the magnitude of a 3-D error exceeds ``1.96 sigma`` a good
  third of the time even when ``sigma`` is right.

A rotation error is a rotation vector (the estimate's rotation composed with the inverse of
the true one, in the axes the covariance is given in).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Coverage", "per_axis_coverage", "joint_coverage", "squared_mahalanobis"]


@dataclass(frozen=True)
class Coverage:
    """How often intervals covered the truth.

    Attributes
    ----------
    fraction : float
        Share of the cases covered (0..1).
    covered : ndarray of bool
        Per case (per case and axis for :func:`per_axis_coverage`).
    statistic : ndarray
        Per case the normalised error: ``|e_i| / sigma_i`` per axis, or ``d^2``.
    bound : float
        What the statistic was compared with (``z``, or ``chi2.ppf(level, dim)``).
    """

    fraction: float
    covered: np.ndarray
    statistic: np.ndarray
    bound: float

    @property
    def count(self) -> int:
        """Number of cases (case-axis pairs per axis) scored."""
        return int(self.covered.size)


def _level_z(level: float) -> float:
    from scipy.stats import norm

    return float(norm.ppf(0.5 + 0.5 * level))


def per_axis_coverage(errors, stderr, level: float = 0.95) -> Coverage:
    """Coverage of the per-axis intervals ``x_i +- z sigma_i``.

    Parameters
    ----------
    errors : array_like of shape (n, k) or (n,)
        Estimate less truth, per case and axis (any unit).
    stderr : array_like, same shape
        One standard deviation per case and axis, same unit.
    level : float
        Two-sided level of the interval (0.95: ``z = 1.96``).

    Returns
    -------
    Coverage
        Over every case-axis pair; ``statistic`` is ``|e| / sigma`` with the input's shape.
    """
    e = np.abs(np.asarray(errors, dtype=float))
    s = np.asarray(stderr, dtype=float)
    if e.shape != s.shape:
        raise ValueError(f"errors {e.shape} and standard errors {s.shape} differ in shape")
    z = _level_z(level)
    with np.errstate(divide="ignore", invalid="ignore"):
        stat = np.where(s > 0, e / s, np.inf)
    covered = stat <= z
    return Coverage(float(covered.mean()) if covered.size else float("nan"), covered, stat, z)


def squared_mahalanobis(errors, covariances) -> np.ndarray:
    """``d^2 = e^T C^-1 e`` per case.

    Parameters
    ----------
    errors : array_like of shape (n, k)
    covariances : array_like of shape (n, k, k)
        Symmetric positive definite, in the errors' unit squared.

    Returns
    -------
    ndarray of shape (n,)
    """
    e = np.atleast_2d(np.asarray(errors, dtype=float))
    C = np.asarray(covariances, dtype=float).reshape(e.shape[0], e.shape[1], e.shape[1])
    return np.array([float(ei @ np.linalg.solve(Ci, ei)) for ei, Ci in zip(e, C)])


def joint_coverage(errors, covariances, level: float = 0.95) -> Coverage:
    """Coverage of the ``level`` confidence ellipsoids ``d^2 <= chi2.ppf(level, k)``.

    Parameters
    ----------
    errors : array_like of shape (n, k)
        Estimate less truth per case (e.g. a rotation error vector, deg).
    covariances : array_like of shape (n, k, k)
        The estimator's covariance of each case, unit squared.
    level : float

    Returns
    -------
    Coverage
        ``statistic`` is ``d^2`` per case, ``bound`` the chi-square quantile.
    """
    from scipy.stats import chi2

    d2 = squared_mahalanobis(errors, covariances)
    bound = float(chi2.ppf(level, np.atleast_2d(np.asarray(errors)).shape[1]))
    covered = d2 <= bound
    return Coverage(float(covered.mean()) if covered.size else float("nan"), covered, d2, bound)
