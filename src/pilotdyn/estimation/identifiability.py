"""Identifiability analysis of a linear regression (issue 15, item 1).

For ``y ≈ B u`` with column-scaled ``Bs = B / scale = U S Vᵀ`` (the scaled unknowns
``ũ = scale ⊙ u``), the record determines the combinations ``c_k = v_kᵀ ũ`` (``v_k`` the
right singular vectors) with standard errors ``σ / s_k``, independently of one another:
a small singular value is a combination of parameters, named by ``v_k``'s largest loadings,
that the record cannot determine, whatever the estimator does with it. A combination is
``undetermined`` when its standard error exceeds :data:`UNDETERMINED` of ``‖y‖``: each scaled
unknown is the size of its parameter's contribution to ``y``, so a combination is measured
against the signal it would have to explain (not against the estimate, which an
ill-conditioned fit makes arbitrarily large; and a combination near zero is not called
undetermined for being small). ``σ / (s_k ‖y‖)`` is the record's noise-to-signal ratio
divided by the singular value. A parameter loading on an undetermined combination by at least
:data:`LOADING` is flagged ``undetermined_combination``.

Standard errors of the combinations are the larger of the least-squares one and a
delete-one-block jackknife (10 blocks), as for the parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Identifiability", "analyse_regressor", "UNDETERMINED", "LOADING"]

#: Relative standard error (to ``‖ũ‖``) above which a combination is ``undetermined``.
UNDETERMINED = 0.10
#: |loading| of a parameter on an undetermined combination from which it is flagged.
LOADING = 0.3


@dataclass(frozen=True)
class Identifiability:
    """What a record determines: the scaled regressor's singular values and directions.

    Attributes
    ----------
    labels : tuple of str
        The unknowns, length n_u (parameter labels; restricted preloads ``m0_eq1``, ...).
    singular_values : ndarray of shape (n_u,)
        Of the column-scaled regressor, decreasing (dimensionless; the largest is at most
        ``sqrt(n_u)``).
    directions : ndarray of shape (n_u, n_u)
        Row k: ``v_k``, the loadings of combination k on the scaled unknowns.
    scale : ndarray of shape (n_u,)
        Column norms of the regressor (units of ``y`` per unit of each unknown).
    values : ndarray of shape (n_u,)
        ``c_k = v_kᵀ (scale ⊙ u)`` at the estimate (units of ``y``).
    stderr : ndarray of shape (n_u,)
        Standard error of each ``c_k`` (units of ``y``).
    relative_stderr : ndarray of shape (n_u,)
        ``stderr / ‖y‖``.
    """

    labels: tuple
    singular_values: np.ndarray
    directions: np.ndarray
    scale: np.ndarray
    values: np.ndarray
    stderr: np.ndarray
    relative_stderr: np.ndarray

    @property
    def undetermined(self) -> np.ndarray:
        """Boolean (n_u,): combination k's relative standard error exceeds :data:`UNDETERMINED`."""
        return self.relative_stderr > UNDETERMINED

    @property
    def condition_number(self) -> float:
        """``s_1 / s_n`` (infinite when the record has fewer equations than unknowns)."""
        return float(self.singular_values[0] / self.singular_values[-1]) if self.singular_values[-1] > 0 else np.inf

    def flagged(self) -> set:
        """Labels of the unknowns that load on an undetermined combination by at least :data:`LOADING`."""
        out = set()
        for k in np.flatnonzero(self.undetermined):
            out |= {self.labels[i] for i in np.flatnonzero(np.abs(self.directions[k]) >= LOADING)}
        return out

    def to_dict(self, top: int = 4) -> dict:
        """JSON-ready: per combination its singular value, largest loadings, value and stderr.

        Parameters
        ----------
        top : int
            Loadings listed per combination (the largest in magnitude, at least 0.05).

        Returns
        -------
        dict
        """
        combos = []
        s0 = float(self.singular_values[0])
        for k in range(len(self.labels)):
            v = self.directions[k]
            order = [i for i in np.argsort(-np.abs(v))[:top] if abs(v[i]) >= 0.05]
            combos.append({"singular_value": float(self.singular_values[k]),
                           "relative_singular_value": float(self.singular_values[k] / s0),
                           "loadings": {self.labels[i]: float(v[i]) for i in order},
                           "value": float(self.values[k]),
                           "stderr": float(self.stderr[k]) if np.isfinite(self.stderr[k]) else None,
                           "relative_stderr": (float(self.relative_stderr[k])
                                               if np.isfinite(self.relative_stderr[k]) else None),
                           "undetermined": bool(self.undetermined[k])})
        return {"unknowns": list(self.labels), "scale": self.scale.tolist(),
                "singular_values": self.singular_values.tolist(),
                "condition_number": self.condition_number if np.isfinite(self.condition_number) else None,
                "undetermined_combinations": int(self.undetermined.sum()),
                "combinations": combos,
                "meaning": "combination k = sum_i loading_i * scale_i * u_i (u the unknowns); "
                           "undetermined: stderr > 10 % of |y| (the target's norm)"}

    def summary(self, indent: str = "  ") -> str:
        """Text lines: one per combination, weakest last."""
        lines = [f"{indent}identifiability: {len(self.labels)} combinations, condition number "
                 f"{self.condition_number:.3g}, {int(self.undetermined.sum())} undetermined "
                 f"(relative standard error > {UNDETERMINED:.0%})"]
        s0 = self.singular_values[0]
        for k in range(len(self.labels)):
            v = self.directions[k]
            order = [i for i in np.argsort(-np.abs(v))[:3] if abs(v[i]) >= 0.05]
            names = " ".join(f"{v[i]:+.2f}·{self.labels[i]}" for i in order)
            lines.append(f"{indent}  s/s1 {self.singular_values[k] / s0:9.2e}  rel. se "
                         f"{self.relative_stderr[k]:9.2e}{' UNDETERMINED' if self.undetermined[k] else ''}  {names}")
        return "\n".join(lines)


def analyse_regressor(B: np.ndarray, y: np.ndarray, u: np.ndarray, labels, blocks: int = 10,
                      groups: np.ndarray | None = None, sigma: float | None = None) -> Identifiability:
    """Singular value analysis of ``y ≈ B u`` at the estimate ``u``.

    Parameters
    ----------
    B : ndarray of shape (n, n_u)
        Regressor (rows: equations).
    y : ndarray of shape (n,)
        Target.
    u : ndarray of shape (n_u,)
        The estimate.
    labels : sequence of str
        Names of the unknowns.
    blocks : int
        Jackknife blocks (contiguous in row order, or over ``groups``).
    groups : ndarray of shape (n,), optional
        Integer block index per row (default: contiguous blocks).
    sigma : float, optional
        Known standard deviation of the equation errors (whitened rows: 1); default from the
        residual. With ``blocks = 0`` no jackknife is done.

    Returns
    -------
    Identifiability
    """
    n, nu = B.shape
    scale = np.linalg.norm(B, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    Bs = B / scale
    # only V is used: the full U (n x n, 288 MB and 0.4 s for a 30 s record) only when there are
    # fewer equations than unknowns, where the complete V holds the null directions
    _, s, Vt = np.linalg.svd(Bs, full_matrices=n < nu)
    s = np.r_[s, np.zeros(nu - s.size)]          # fewer equations than unknowns: null directions
    us = scale * u
    resid = B @ u - y
    if sigma is None:
        sigma = np.sqrt(float(resid @ resid) / max(n - nu, 1))
    with np.errstate(divide="ignore"):
        se = np.where(s > 0, sigma / np.where(s > 0, s, 1.0), np.inf)
    size = float(np.linalg.norm(y)) or 1.0
    if blocks == 0:
        return Identifiability(labels=tuple(labels), singular_values=s, directions=Vt, scale=scale,
                               values=Vt @ us, stderr=se, relative_stderr=se / size)
    if groups is None:
        groups = np.minimum((np.arange(n) * blocks) // max(n, 1), blocks - 1)
    jack = []
    for b in range(blocks):
        m = groups != b
        sol, *_ = np.linalg.lstsq(Bs[m], y[m], rcond=None)  # noqa: the null directions stay inf
        jack.append(Vt @ sol)
    jack = np.array(jack)
    se_j = np.sqrt((blocks - 1) / blocks * np.sum((jack - jack.mean(axis=0)) ** 2, axis=0))
    se = np.maximum(se, se_j)
    return Identifiability(labels=tuple(labels), singular_values=s, directions=Vt, scale=scale,
                           values=Vt @ us, stderr=se, relative_stderr=se / size)
