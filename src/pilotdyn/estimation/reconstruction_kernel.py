"""Compiled (numba) Gauss-Newton of the over-constrained kinematic inversion (Eq. 9).

:func:`pilotdyn.estimation.reconstruction.reconstruct` solves, per sample, the weighted least
squares of the driving constraints (collective angle, each IMU's position relative to the seat
and orientation) with the grasp's closure kept exactly, by Gauss-Newton on the KKT system of
Eq. 9. Its NumPy path runs every sample at once, one vectorised kinematic pass per iteration;
this module runs the same iteration sample by sample in compiled code, with the kinematic
kernels of :mod:`pilotdyn.model.compiled` (joint placements, frame placements, ``log6``, the
weld's residual and Jacobian). Same equations, same start (the initial configuration with the
measured collective angle), same stopping rule (a step below ``tol`` rad), same null-space
solve of each step (the 6 dependent coordinates by Gaussian elimination with partial pivoting,
the 2 independent ones from the 2×2 reduced system); the two paths agree to round-off
(``tests/test_estimation_reconstruction.py``).

What it does not do, it reports by a status code and the caller runs the NumPy path instead:
a singular dependent block or reduced system (the NumPy path then eliminates the full KKT
system), a sample that does not converge (the NumPy path names it).
"""

from __future__ import annotations

import math

import numpy as np

from ..model.compiled import (CompiledModel, frame_placement, jit, log6, weld_closure, workspace)

__all__ = ["STATUS_OK", "STATUS_SINGULAR", "STATUS_NOT_CONVERGED", "solve_coordinates"]

#: Status codes of :func:`solve_coordinates`.
STATUS_OK, STATUS_SINGULAR, STATUS_NOT_CONVERGED = 0, 1, 2


@jit
def _pivoted_solve(M, n, k):
    """``A⁻¹ B`` in place for ``M = [A | B]`` (n, n + k): Gaussian elimination with partial
    pivoting (the pivots of LAPACK's ``gesv``), the solution left in ``M[:, n:]``; False if a
    pivot is exactly zero or the solution is not finite."""
    for j in range(n):
        p = j
        big = abs(M[j, j])
        for i in range(j + 1, n):
            if abs(M[i, j]) > big:
                big = abs(M[i, j])
                p = i
        if p != j:
            for c in range(n + k):
                tmp = M[j, c]
                M[j, c] = M[p, c]
                M[p, c] = tmp
        pivot = M[j, j]
        if pivot == 0.0:
            return False
        for i in range(j + 1, n):
            f = M[i, j] / pivot
            for c in range(j + 1, n + k):
                M[i, c] -= f * M[j, c]
    for c in range(n, n + k):
        for i in range(n - 1, -1, -1):
            acc = M[i, c]
            for j in range(i + 1, n):
                acc -= M[i, j] * M[j, c]
            x = acc / M[i, i]
            if not math.isfinite(x):
                return False
            M[i, c] = x
    return True


@jit
def _step(H, g, C, c, dep, ind, M, xp, N, out):
    """argmin 1/2 x^T H x - g^T x subject to C x = c (H (nv, nv), C (6, nv)) by the null-space
    method of :func:`pilotdyn.estimation.reconstruction.reconstruct`'s NumPy path: ``x = x_p + N y``
    with the dependent coordinates ``dep`` from ``C``'s block, the independent ``ind`` (2) free.
    False if the dependent block or the reduced 2×2 system is singular."""
    nd = dep.shape[0]
    nv = H.shape[0]
    for i in range(nd):
        for a in range(nd):
            M[i, a] = C[i, dep[a]]
        M[i, nd] = c[i]
        M[i, nd + 1] = C[i, ind[0]]
        M[i, nd + 2] = C[i, ind[1]]
    if not _pivoted_solve(M, nd, 3):
        return False
    for i in range(nv):
        xp[i] = 0.0
        N[i, 0] = 0.0
        N[i, 1] = 0.0
    for a in range(nd):
        xp[dep[a]] = M[a, nd]
        N[dep[a], 0] = -M[a, nd + 1]
        N[dep[a], 1] = -M[a, nd + 2]
    N[ind[0], 0] = 1.0
    N[ind[1], 1] = 1.0
    # reduced system Hr y = gr, Hr = N^T H N, gr = N^T (g - H x_p)
    h00 = h01 = h10 = h11 = 0.0
    g0 = g1 = 0.0
    for i in range(nv):
        hn0 = 0.0
        hn1 = 0.0
        hx = 0.0
        for j in range(nv):
            hn0 += H[i, j] * N[j, 0]
            hn1 += H[i, j] * N[j, 1]
            hx += H[i, j] * xp[j]
        h00 += N[i, 0] * hn0
        h01 += N[i, 0] * hn1
        h10 += N[i, 1] * hn0
        h11 += N[i, 1] * hn1
        g0 += N[i, 0] * (g[i] - hx)
        g1 += N[i, 1] * (g[i] - hx)
    det = h00 * h11 - h01 * h10
    if not det > 1e-13 * (h00 * h11):
        return False
    y0 = (h11 * g0 - h01 * g1) / det
    y1 = (h00 * g1 - h10 * g0) / det
    for i in range(nv):
        out[i] = xp[i] + N[i, 0] * y0 + N[i, 1] * y1
    return True


@jit
def _solve_coordinates(Q, coll, rel_pos, rot_meas, Wq, spring, coll_index, dep, ind, tol, max_iter,
                       imu_joints, imu_R, imu_p, iterations, parents, axes, idx_v, placement_R,
                       placement_p, weld_joints, weld_R, weld_p):
    """Gauss-Newton of Eq. 9 on every sample, in place on ``Q`` (n, nv) (the starting
    configurations on entry); returns ``(status, k)``, ``k`` the sample that stopped it."""
    n, nv = Q.shape
    n_imu = imu_joints.shape[0]
    m = 1 + 6 * n_imu
    ws = workspace(parents.shape[0], nv)
    R, p = ws[0], ws[1]
    r = np.empty(m)
    J = np.zeros((m, nv))
    WJ = np.empty((m, nv))
    phi = np.empty(6)
    C = np.empty((6, nv))
    c = np.empty(6)
    H = np.empty((nv, nv))
    g = np.empty(nv)
    M = np.empty((6, 9))
    xp = np.empty(nv)
    N = np.empty((nv, 2))
    dq = np.empty(nv)
    Rf = np.empty((3, 3))
    pf = np.empty(3)
    Rrel = np.empty((3, 3))
    zero3 = np.zeros(3)
    lg = np.empty(6)
    J[0, coll_index] = 1.0
    for k in range(n):
        q = Q[k]
        converged = False
        for it in range(max_iter):
            weld_closure(q, parents, axes, idx_v, placement_R, placement_p, weld_joints, weld_R, weld_p,
                         ws, phi, C)
            # driving residuals and their Jacobian (collective, then per IMU position, orientation;
            # the same entries are written at every iteration, the others stay zero)
            r[0] = q[coll_index] - coll[k]
            for s in range(n_imu):
                row = 1 + 6 * s
                frame_placement(R, p, imu_joints[s], imu_R[s], imu_p[s], Rf, pf)
                j = imu_joints[s]
                while j > 0:
                    col = idx_v[j]
                    a = axes[j]
                    z0, z1, z2 = R[j, 0, a], R[j, 1, a], R[j, 2, a]
                    d0, d1, d2 = pf[0] - p[j, 0], pf[1] - p[j, 1], pf[2] - p[j, 2]
                    J[row, col] = z1 * d2 - z2 * d1
                    J[row + 1, col] = z2 * d0 - z0 * d2
                    J[row + 2, col] = z0 * d1 - z1 * d0
                    J[row + 3, col] = z0
                    J[row + 4, col] = z1
                    J[row + 5, col] = z2
                    j = parents[j]
                for a in range(3):
                    r[row + a] = pf[a] - rel_pos[k, 3 * s + a]
                    for b in range(3):
                        Rrel[a, b] = (Rf[a, 0] * rot_meas[s, k, b, 0] + Rf[a, 1] * rot_meas[s, k, b, 1]
                                      + Rf[a, 2] * rot_meas[s, k, b, 2])
                log6(Rrel, zero3, lg)
                r[row + 3] = lg[3]
                r[row + 4] = lg[4]
                r[row + 5] = lg[5]
            # normal equations H = J^T W J + K, g = -J^T W r; closure C dq = -phi (Eq. 9)
            for i in range(m):
                for a in range(nv):
                    WJ[i, a] = Wq[i] * J[i, a]
            for a in range(nv):
                for b in range(a + 1):
                    s_ = 0.0
                    for i in range(m):
                        s_ += J[i, a] * WJ[i, b]
                    H[a, b] = s_
                    H[b, a] = s_
                H[a, a] += spring
                s_ = 0.0
                for i in range(m):
                    s_ += WJ[i, a] * r[i]
                g[a] = -s_
            for i in range(6):
                c[i] = -phi[i]
            if not _step(H, g, C, c, dep, ind, M, xp, N, dq):
                return STATUS_SINGULAR, k
            big = 0.0
            for a in range(nv):
                q[a] += dq[a]
                big = max(big, abs(dq[a]))
            if not math.isfinite(big):
                return STATUS_SINGULAR, k
            if big < tol:
                converged = True
                iterations[k] = it + 1
                break
        if not converged:
            return STATUS_NOT_CONVERGED, k
    return STATUS_OK, n


def solve_coordinates(cm: CompiledModel, imu_frames: list, q_start: np.ndarray, collective: np.ndarray,
                      rel_pos: np.ndarray, rot_meas: np.ndarray, weights: np.ndarray, joint_spring: float,
                      collective_index: int, split: tuple, tol: float = 1e-10,
                      max_iter: int = 30) -> tuple[int, int, np.ndarray, np.ndarray]:
    """Coordinates of every sample by Gauss-Newton on Eq. 9, compiled.

    Parameters
    ----------
    cm : CompiledModel
        The mechanism (:func:`pilotdyn.model.compiled.compiled_model`).
    imu_frames : list of (int, (ndarray, ndarray))
        Per sensor: its parent joint and placement ``(R (3, 3), p (3,) m)`` in that joint's frame.
    q_start : ndarray of shape (n, nv)
        rad, the starting configuration of each sample.
    collective : ndarray of shape (n,)
        rad, the measured collective angle.
    rel_pos : ndarray of shape (n, 3 s)
        m, world: each sensor's measured position relative to the seat.
    rot_meas : ndarray of shape (s, n, 3, 3)
        Each sensor's measured orientation, sensor to world.
    weights : ndarray of shape (1 + 6 s,)
        ``K_c`` of the driving constraints: collective (1/rad^2), then per sensor position
        (1/m^2) and orientation (1/rad^2), world axes.
    joint_spring : float
        ``K = k I`` on the coordinates.
    collective_index : int
        Coordinate of the collective.
    split : (ndarray, ndarray)
        The 6 dependent and 2 independent coordinates of the null-space solve.
    tol : float
        rad: a sample stops after a step whose largest component is below it.
    max_iter : int
        Gauss-Newton iterations per sample.

    Returns
    -------
    status : int
        :data:`STATUS_OK`, or :data:`STATUS_SINGULAR` / :data:`STATUS_NOT_CONVERGED` for the
        NumPy path to take over (it eliminates the full KKT system, or names the sample).
    k : int
        The sample that stopped the kernel (n when it finished).
    Q : ndarray of shape (n, nv)
        rad, the coordinates (valid up to sample ``k``).
    iterations : ndarray of shape (n,), int64
        Gauss-Newton steps taken by each sample.
    """
    Q = np.array(q_start, dtype=float, order="C")
    n = Q.shape[0]
    iterations = np.zeros(n, dtype=np.int64)
    joints = np.array([f[0] for f in imu_frames], dtype=np.int64)
    imu_R = np.ascontiguousarray([f[1][0] for f in imu_frames], dtype=float)
    imu_p = np.ascontiguousarray([f[1][1] for f in imu_frames], dtype=float)
    a = cm.arrays()
    status, k = _solve_coordinates(Q, np.ascontiguousarray(collective, dtype=float),
                                   np.ascontiguousarray(rel_pos, dtype=float),
                                   np.ascontiguousarray(rot_meas, dtype=float),
                                   np.ascontiguousarray(weights, dtype=float), float(joint_spring),
                                   int(collective_index), np.ascontiguousarray(split[0], dtype=np.int64),
                                   np.ascontiguousarray(split[1], dtype=np.int64), float(tol), int(max_iter),
                                   joints, imu_R, imu_p, iterations, *a[:5], *a[9:12])
    return int(status), int(k), Q, iterations
