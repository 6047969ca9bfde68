"""Initial placement of the whole pilot in the cockpit (paper Section 2.2, Fig. 2).

The same kineto-static inverse kinematics as the motion reconstruction
(:mod:`pilotdyn.estimation.reconstruction`, Eqs. 3-9): every joint coordinate is reacted by a dummy
spring ``K`` (unstretched in the standing default pose of Fig. 1), and the targets are
*relaxed driving constraints* (Eq. 9): stiff dummy springs ``K_c`` between each target point
(or axis) of the pilot and its place in the cockpit. The placed pose is the static
equilibrium of that dummy system,

    min_q  1/2 r(q)^T K_c r(q) + 1/2 (q - q_ref)^T K (q - q_ref),   lo <= q <= hi,

reached by Gauss-Newton steps from the standing pose, each step the solution of the
regularised KKT system of Eqs. 3 and 9,

    [ K   G^T      ] [dq    ]   [-K (q - q_ref)]
    [ G  -K_c^{-1} ] [lambda] = [-r            ],

(with the coordinates held at an anatomical end stop removed), with a backtracking line
search on the dummy energy. The anatomical ranges ``lo, hi`` are
:data:`pilotdyn.model.pilot.JOINT_RANGES_DEG`. The redundancy of the pilot (46 coordinates, 28
target equations) is resolved by the springs: the posture closest to standing, weighted by
``K``, that meets the targets.

Targets (the names used in errors and in :attr:`Placement.errors`):

============== ========================================================================
``seat``        the ischial point on the seat-pan plane, on the seat's centre line
``thighs``      a contact: the back of each thigh above the knee (``*_thigh_underside``,
                :data:`pilotdyn.model.pilot.THIGH_UNDERSIDE_DEPTH` behind the knee centre) on
                or above the seat-pan plane, a one-sided constraint active only when it would
                pass through the pan
``backrest``    the buttock point and the upper-back point on the backrest plane
``collective``  the left hand's grip point on the collective handle point, the hand's
                long axis at the grip angle (default 60 deg, the oblique power grip) from
                the handle axis and its flexion axis (X) in their plane, the long axis in
                the plane of handle axis and forearm (the grip of
                :func:`pilotdyn.model.mechanism.place_arm`)
``cyclic``      the right hand's grip point on the cyclic grip, its X along the stick
``left_pedal``, ``right_pedal``  the ball of the foot on the pedal point, the sole on the plate
============== ========================================================================

Every target is met within :data:`TOLERANCE_M` (1 mm; axes within 1 mrad) or
:func:`place_pilot` raises a :class:`~pilotdyn.errors.ConfigurationError` naming the target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..errors import ConfigurationError
from ..toml_text import toml_value
from .cockpit_full import FullCockpit
from .kinematics import skew
from .mechanism import GRIP_ANGLE
from .pilot import PilotModel

__all__ = ["Placement", "place_pilot", "TARGETS", "TOLERANCE_M", "TOLERANCE_RAD", "DUMMY_SPRINGS"]

TOLERANCE_M = 1e-3
TOLERANCE_RAD = 1e-3
TARGETS = ("seat", "thighs", "backrest", "collective", "cyclic", "left_pedal", "right_pedal")
_TARGET_TEXT = {
    "seat": ("the seat pan", "seat.pan_angle_deg"),
    "thighs": ("the pedals with the thighs clear of the seat pan", "pedals.left, pedals.right, seat.pan_angle_deg"),
    "backrest": ("the backrest", "seat.backrest_angle_deg"),
    "collective": ("the collective grip with the left hand", "collective.hinge, collective.length, collective.elevation_deg"),
    "cyclic": ("the cyclic grip with the right hand", "cyclic.pivot, cyclic.length, cyclic.tilt_deg"),
    "left_pedal": ("the left pedal", "pedals.left, pedals.plate_angle_deg"),
    "right_pedal": ("the right pedal", "pedals.right, pedals.plate_angle_deg"),
}

# Dummy spring stiffness per joint (N m/rad in the dummy problem): stiff spine and neck keep
# the trunk and head upright, stiff wrists and ankles keep them near neutral, the big joints
# of arms and legs take the motion. The root's translation has a token spring, its rotation
# (pelvis orientation) one as stiff as the spine's, so that the pelvis does not spin. With
# root and spine at 10-20 the belted trunk leaned about 10 deg towards the cyclic and the left
# arm reached out straight (elbow flexion 46 deg, default male); at 200-400 the trunk stays
# upright (head within 2 cm of the centre line), the arms do the reaching (elbow 71 deg), and
# 60 of 60 subjects of 1.50-1.95 m are placed, in 0.1-0.4 s (measured 2026-12-15).
DUMMY_SPRINGS = {"root_translation": 1e-3, "root_rotation": 200.0, "pelvis": 400.0, "waist": 400.0, "lower_neck": 50.0, "upper_neck": 50.0,
                 "shoulder": 2.0, "elbow": 1.0, "wrist": 5.0, "hip": 1.0, "knee": 1.0, "ankle": 5.0}
TARGET_STIFFNESS = {"position": 1e8, "axis": 1e6}  # K_c: N/m and N m/rad (dummy problem)
START_ROOT = (0.12, 0.0, 0.12)  # m, MIDH of the standing pilot at the start, seat frame


@dataclass(frozen=True)
class Placement:
    """The pilot placed in the cockpit.

    Attributes
    ----------
    pilot : PilotModel
    cockpit : FullCockpit
    q : ndarray of shape (46,)
        Placed coordinates (rad; root translation m), base = seat frame.
    positions : dict
        Seat-frame positions (m) of every body origin (joint centre) and named point.
    errors : dict
        target -> {"distance": m, "angle": rad}, what is left of each target.
    at_limit : tuple of str
        Coordinates held at an end of their anatomical range.
    iterations : int
    grip_angle : float
        rad, angle between the left hand's long axis and the collective's handle axis.
    pedal_shift : float
        m, how far the pedals were brought aft by their adjustment to keep the thighs clear
        of the seat pan (0 for most pilots); ``cockpit`` holds the adjusted pedals.
    """

    pilot: PilotModel
    cockpit: FullCockpit
    q: np.ndarray
    positions: dict
    errors: dict
    at_limit: tuple
    iterations: int
    grip_angle: float = GRIP_ANGLE
    pedal_shift: float = 0.0

    def angles_deg(self) -> dict:
        """Joint coordinates in degrees (root translation in m), by name."""
        return {n: (float(v) if n.startswith("root_t") else float(np.rad2deg(v)))
                for n, v in zip(self.pilot.coordinates, self.q)}


def _spring_vector(pilot: PilotModel) -> np.ndarray:
    k = np.empty(pilot.nq)
    for i, name in enumerate(pilot.coordinates):
        if name.startswith("root_"):
            k[i] = DUMMY_SPRINGS["root_translation" if name.startswith("root_t") else "root_rotation"]
            continue
        joint = name.rsplit("_", 1)[0]
        kind = joint.split("_", 1)[1] if joint.startswith(("left_", "right_")) else joint
        k[i] = DUMMY_SPRINGS[kind]
    return k


_SEAT_KEYS = ("ischia_pan", "ischia_y", "left_thigh_underside", "right_thigh_underside", "buttock", "upper_back")


class _Targets:
    """Residuals r (weighted groups) and their Jacobian G at q."""

    def __init__(self, pilot: PilotModel, cockpit: FullCockpit, grip_angle: float):
        self.pilot, self.ck = pilot, cockpit
        # the handle axis in the left hand's frame (X the flexion axis, -Z the long axis):
        # a = sin(gamma) X + cos(gamma) u, the grip of pilotdyn.model.mechanism.place_arm
        self.handle_in_hand = np.array([np.sin(grip_angle), 0.0, -np.cos(grip_angle)])
        self.data = pilot.model.createData()
        f = dict(pilot.body_frames, **pilot.point_frames)
        self.f = f
        seat, coll, cyc, ped = cockpit.seat, cockpit.collective, cockpit.cyclic, cockpit.pedals
        self.n_pan, self.n_back = seat.pan_normal, seat.backrest_normal
        self.H, self.a = coll.handle_point, coll.handle_axis
        self.G, self.s_axis = cyc.grip, cyc.axis
        self.s, self.start_values = 1.0, None
        self.P = {"left": ped.left, "right": ped.right}
        self.n_ped = ped.normal
        # (target, kind) per row
        rows = [("seat", "position")] * 2 + [("thighs", "position")] * 2 + [("backrest", "position")] * 2
        rows += [("collective", "position")] * 3 + [("collective", "axis")] * 4
        rows += [("cyclic", "position")] * 3 + [("cyclic", "axis")] * 3
        for side in ("left", "right"):
            rows += [(f"{side}_pedal", "position")] * 3 + [(f"{side}_pedal", "axis")] * 3
        self.rows = rows
        self.weights = np.array([TARGET_STIFFNESS[k] for _, k in rows])

    def start(self, q0):
        """Record the targets' values in the starting pose: pseudo-time s = 0."""
        self.s = 0.0
        self.start_values = None
        r0, _ = self.evaluate(q0, jacobian=False)
        self.start_values = self._raw
        self.axes0 = dict(self._axes)

    def _goal(self, key, final):
        """Goal of one target at pseudo-time s: linear for points and offsets, slerp for axes.

        The pilot sits down first (seat and backrest over the first half of the pseudo-time)
        and then reaches for the controls (second half), as a pilot boards: moving all goals
        at once jammed the trunk against its ranges for some statures.
        """
        s = min(1.0, 2.0 * self.s) if key in _SEAT_KEYS else max(0.0, 2.0 * self.s - 1.0)
        if self.start_values is None or s >= 1.0:
            return final
        if key in self._axes:
            d0, d1 = self.axes0[key], final
            ang = np.arccos(np.clip(d0 @ d1, -1.0, 1.0))
            if ang < 1e-12:
                return d1
            return (np.sin((1 - s) * ang) * d0 + np.sin(s * ang) * d1) / np.sin(ang)
        return (1 - s) * self.start_values[key] + s * final

    def evaluate(self, q, jacobian=True):
        """Residuals r (goal at the current pseudo-time ``self.s``) and Jacobian G at q."""
        model, data, f = self.pilot.model, self.data, self.f
        if jacobian:
            pin.computeJointJacobians(model, data, q)
        else:
            pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        self._raw, self._axes = {}, {}

        def pos(name):
            return data.oMf[f[name]].translation

        def rot(name):
            return data.oMf[f[name]].rotation

        def jac(name):
            return pin.getFrameJacobian(model, data, f[name], lwa) if jacobian else None

        r, J = [], []

        def value(key, v, final):
            self._raw[key] = np.array(v, dtype=float)
            return v - self._goal(key, final)

        def axis(key, d, final):
            self._axes[key] = d.copy()
            goal = self._goal(key, final)
            return np.cross(d, goal), goal

        def add(res, jrows):
            r.extend(np.atleast_1d(res))
            if jacobian:
                J.extend(np.atleast_2d(jrows))

        # seat and backrest
        Ji, Jb, Ju = jac("ischia"), jac("buttock"), jac("upper_back")
        add(value("ischia_pan", self.n_pan @ pos("ischia"), 0.0), None if Ji is None else self.n_pan @ Ji[:3])
        add(value("ischia_y", pos("ischia")[1], 0.0), None if Ji is None else Ji[1])
        # thighs: one-sided contact with the pan, a residual only where the thigh would enter it
        for side in ("left", "right"):
            key = f"{side}_thigh_underside"
            depth = value(key, self.n_pan @ pos(key), 0.0)
            Jt = jac(key)
            add(min(depth, 0.0), None if Jt is None else (self.n_pan @ Jt[:3]) * (depth < 0.0))
        add(value("buttock", self.n_back @ pos("buttock"), 0.0), None if Jb is None else self.n_back @ Jb[:3])
        add(value("upper_back", self.n_back @ pos("upper_back"), 0.0), None if Ju is None else self.n_back @ Ju[:3])
        # collective: position, the hand's handle direction (handle_in_hand) along the handle
        # axis, long axis in the (a, forearm) plane
        Jg, Jh, Jf = jac("left_grip"), jac("left_hand"), jac("left_forearm")
        add(value("left_grip", pos("left_grip"), self.H), None if Jg is None else Jg[:3])
        X = rot("left_hand") @ self.handle_in_hand
        res, goal = axis("left_hand_x", X, self.a)
        add(res, None if Jh is None else skew(goal) @ skew(X) @ Jh[3:])
        u = -rot("left_hand")[:, 2]
        xf = -rot("left_forearm")[:, 2]
        c = np.cross(self.a, xf)
        add(value("left_hand_plane", u @ c, 0.0),
            None if Jh is None else np.cross(u, c) @ Jh[3:] + np.cross(xf, np.cross(u, self.a)) @ Jf[3:])
        # cyclic
        Jg, Jh = jac("right_grip"), jac("right_hand")
        add(value("right_grip", pos("right_grip"), self.G), None if Jg is None else Jg[:3])
        X = rot("right_hand")[:, 0]
        res, goal = axis("right_hand_x", X, self.s_axis)
        add(res, None if Jh is None else skew(goal) @ skew(X) @ Jh[3:])
        # pedals
        for side in ("left", "right"):
            Jp, Jft = jac(f"{side}_ball"), jac(f"{side}_foot")
            add(value(f"{side}_ball", pos(f"{side}_ball"), self.P[side]), None if Jp is None else Jp[:3])
            Z = rot(f"{side}_foot")[:, 2]
            res, goal = axis(f"{side}_sole", Z, self.n_ped)
            add(res, None if Jft is None else skew(goal) @ skew(Z) @ Jft[3:])
        return np.array(r), (np.array(J) if jacobian else None)

    def errors(self, q) -> dict:
        """Distance (m) and angle (rad) left of each target, at the final goals (s = 1)."""
        s_saved, self.s = self.s, 1.0
        r, _ = self.evaluate(q, jacobian=False)
        self.s = s_saved
        out = {t: {"distance": 0.0, "angle": 0.0} for t in TARGETS}
        i = 0
        groups = {}
        for k, (t, kind) in enumerate(self.rows):
            groups.setdefault((t, kind), []).append(k)
        for (t, kind), idx in groups.items():
            v = r[idx]
            if t == "collective" and kind == "axis":   # cross product (3) and the plane condition
                val = max(float(np.arcsin(min(1.0, np.linalg.norm(v[:3])))), float(np.arcsin(min(1.0, abs(v[3])))))
            elif kind == "axis":
                val = float(np.arcsin(min(1.0, np.linalg.norm(v))))
            elif t in ("seat", "thighs", "backrest"):
                val = float(np.max(np.abs(v)))
            else:
                val = float(np.linalg.norm(v))
            out[t]["distance" if kind == "position" else "angle"] = val
            i += 1
        return out


def place_pilot(pilot: PilotModel, cockpit: FullCockpit | None = None, *, max_iter: int = 400,
                tol: float = 1e-11, check: bool = True,
                grip_angle: float = GRIP_ANGLE) -> Placement:
    """Kineto-static placement of the pilot from the standing pose into the cockpit.

    Parameters
    ----------
    pilot : PilotModel
    cockpit : FullCockpit, optional
        Default: the documented medium-helicopter cockpit.
    max_iter : int
        Gauss-Newton iterations.
    tol : float
        Convergence: largest coordinate step (rad or m).
    check : bool
        Raise when a target is missed (default); False returns the best compromise, for
        diagnosis and drawing.
    grip_angle : float
        rad, angle between the left hand's long axis and the handle axis (default
        :data:`pilotdyn.model.mechanism.GRIP_ANGLE_DEG`, 60 deg); 90 deg holds the hand square to it.

    Returns
    -------
    Placement

    Raises
    ------
    ConfigurationError
        A target is missed by more than 1 mm (1 mrad for axes) with every joint within its
        anatomical range; the message names the target and the cockpit fields involved.
    """
    cockpit = cockpit or FullCockpit()
    targets = _Targets(pilot, cockpit, grip_angle)
    lo, hi = pilot.ranges()
    k = _spring_vector(pilot)
    q = pilot.neutral(START_ROOT)
    q_ref = q.copy()
    W = targets.weights
    # 1. sit down and reach the controls without the thighs' contact (weight ~0): the contact,
    # active from the standing pose on, jammed the path of every subject (measured: 8 of 8)
    thighs = np.array([row[0] == "thighs" for row in targets.rows])
    W_sit = np.where(thighs, 1e-9, W)
    others = tuple(t for t in TARGETS if t != "thighs")
    q, it, errors = _solve(targets, q, q_ref, k, W_sit, lo, hi, tol, max_iter)
    if any(not _met(errors[t]) for t in others):
        q_fine, it_fine, errors_fine = _solve(targets, pilot.neutral(START_ROOT), q_ref, k, W_sit, lo, hi, tol,
                                              max_iter, FINE_STAGES, FINE_STAGE_ITERATIONS)
        it += it_fine
        if sum(_met(errors_fine[t]) for t in others) >= sum(_met(errors[t]) for t in others):
            q, errors = q_fine, errors_fine
    # 2. where a thigh passes through the seat pan, lift it out from the placed pose, every
    # other target kept (a continuation of its own: the contact's goal moves from the
    # penetration to the pan); pilots whose thighs are clear are not touched
    # and, when the feet then no longer reach, bring the pedals aft in 2 cm steps of their
    # adjustment (Pedals.aft_travel), as a short pilot adjusts them
    pedal_shift = 0.0
    if not _met(errors["thighs"]) and all(_met(errors[t]) for t in others):
        def lift(shift):
            ck = _pedals_aft(cockpit, shift)
            t_lift = _Targets(pilot, ck, grip_angle)
            q_l, it_l, err_l = _solve(t_lift, q, q_ref, k, W, lo, hi, tol, max_iter)
            return all(_met(err_l[t]) for t in TARGETS), (q_l, it_l, err_l, ck, t_lift, shift)

        ok, best = lift(0.0)
        travel = float(cockpit.pedals.aft_travel)
        if not ok and travel > 0:
            # the first 4 cm step of the adjustment that works, then 2 cm back if that works too
            # (a bisection over the whole travel failed: pedals brought too close do not work
            # either, for the 1.65 m female)
            previous = 0.0
            for shift in np.append(np.arange(0.04, travel, 0.04), travel):
                it += best[1]
                ok, best = lift(float(shift))
                if ok:
                    if shift - previous > 0.02 + 1e-9:
                        it += best[1]
                        ok_back, back = lift(float(shift) - 0.02)
                        if ok_back:
                            best = back
                    break
                previous = float(shift)
        it += best[1]
        if ok or not check:
            q, _, errors, cockpit, targets, pedal_shift = best
            pedal_shift = float(pedal_shift)
        else:
            errors = best[2]
    positions = pilot.positions(q)
    at_limit = tuple(n for n, v, a, b in zip(pilot.coordinates, q, lo, hi) if v <= a + 1e-9 or v >= b - 1e-9)
    missed = [t for t in TARGETS if not _met(errors[t])]
    if check and missed == ["thighs"] or (check and "thighs" in missed and
                                          all(_met(errors[t]) for t in others)):
        raise ConfigurationError(
            f"placement: the pilot ({pilot.subject.sex}, {pilot.subject.height:.2f} m) reaches the controls "
            f"only with the thighs {errors['thighs']['distance'] * 1e3:.0f} mm into the seat pan (check cockpit "
            f"{_TARGET_TEXT['thighs'][1]}: pedals closer or higher for a short pilot)")
    if check and missed:
        # relaxed constraints spread an unreachable target's miss over the others: with the
        # pilot belted to the seat (seat and backrest kept), try each control alone
        culprit = None
        for t in ("collective", "cyclic", "left_pedal", "right_pedal"):
            keep = ("seat", "backrest", t)
            W_t = np.where([row[0] in keep for row in targets.rows], W, 1e-9)
            _, _, err_t = _solve(targets, pilot.neutral(START_ROOT), q_ref, k, W_t, lo, hi, tol, max_iter,
                                 FINE_STAGES, FINE_STAGE_ITERATIONS)
            if not _met(err_t[t]) or not _met(err_t["seat"]) or not _met(err_t["backrest"]):
                culprit, errors = t, err_t
                break
        def miss_text(t):
            d, ang = errors[t]["distance"], errors[t]["angle"]
            return f"{d * 1e3:.0f} mm away" if d > TOLERANCE_M else f"misaligned by {np.rad2deg(ang):.1f} deg"

        if culprit is None:
            # each control is reachable alone: it is their combination that does not fit
            listed = ", ".join(f"{t!r} {miss_text(t)}" for t in missed if t != "thighs")
            raise ConfigurationError(
                f"placement: the pilot ({pilot.subject.sex}, {pilot.subject.height:.2f} m) reaches each "
                f"control alone but not all of them together with every joint within its anatomical "
                f"range: {listed} (check the cockpit's pedals, collective and cyclic positions)")
        t = culprit
        what, fields = _TARGET_TEXT[t]
        miss = miss_text(t)
        raise ConfigurationError(
            f"placement: the pilot ({pilot.subject.sex}, {pilot.subject.height:.2f} m) cannot reach {what} "
            f"with every joint within its anatomical range: target {t!r} is {miss} (check cockpit {fields})")
    return Placement(pilot=pilot, cockpit=cockpit, grip_angle=float(grip_angle), q=q, positions=positions, errors=errors,
                     at_limit=at_limit, iterations=it, pedal_shift=pedal_shift)


def _pedals_aft(cockpit: FullCockpit, shift: float) -> FullCockpit:
    """The cockpit with both pedals ``shift`` m aft (seat-frame -X), their travel reduced."""
    if shift == 0.0:
        return cockpit
    from dataclasses import replace

    ped = cockpit.pedals
    back = np.array([shift, 0.0, 0.0])
    return replace(cockpit, pedals=replace(ped, left=ped.left - back, right=ped.right - back,
                                           aft_travel=max(0.0, ped.aft_travel - shift)))


def _met(err) -> bool:
    return err["distance"] <= TOLERANCE_M and err["angle"] <= TOLERANCE_RAD


def _solve(targets, q, q_ref, k, W, lo, hi, tol, max_iter, stages=None, stage_iterations=None):
    """Kineto-static analysis in pseudo-time: the goals move from their standing values (s = 0)
    to the cockpit (s = 1) in ``stages`` steps (default :data:`STAGES`), the equilibrium
    followed at each."""
    stages = STAGES if stages is None else stages
    stage_iterations = STAGE_ITERATIONS if stage_iterations is None else stage_iterations
    targets.start(q)
    it = 0
    for stage in range(1, stages + 1):
        targets.s = stage / stages
        final = stage == stages
        q, n = _equilibrium(targets, q, q_ref, k, W, lo, hi, tol if final else 1e-6,
                            max_iter if final else stage_iterations)
        it += n
    return q, it, targets.errors(q)


STAGE_ITERATIONS = 10  # Gauss-Newton iterations per intermediate step
STAGES = 20  # pseudo-time steps of the kineto-static analysis, standing (s = 0) to seated (s = 1)
# the finer continuation tried when the first one misses a target: the path of a tall pilot
# (1.95 m) through the joint end stops needs it (measured: 20 x 10 misses the pedals by about
# 0.5 m, 60 x 20 places him); it costs about twice as much
FINE_STAGES, FINE_STAGE_ITERATIONS = 60, 20


def _equilibrium(targets, q, q_ref, k, W, lo, hi, tol, max_iter):
    """Static equilibrium of the dummy system at the current goals: projected Gauss-Newton."""
    nq = q.size

    def energy(qq):
        r, _ = targets.evaluate(qq, jacobian=False)
        d = qq - q_ref
        return 0.5 * r @ (W * r) + 0.5 * d @ (k * d)

    e = energy(q)
    for it in range(1, max_iter + 1):
        r, G = targets.evaluate(q)
        grad = G.T @ (W * r) + k * (q - q_ref)
        at_lo = q <= lo + 1e-12
        at_hi = q >= hi - 1e-12
        # end stops: hold a coordinate at its bound while the energy pushes it outwards
        fixed = (at_lo & (grad > 0)) | (at_hi & (grad < 0))
        for _ in range(nq):
            free = ~fixed
            Gf = G[:, free]
            m = int(free.sum())
            kkt = np.block([[np.diag(k[free]), Gf.T], [Gf, -np.diag(1.0 / W)]])
            rhs = np.concatenate([-k[free] * (q - q_ref)[free], -r])
            dq = np.zeros(nq)
            dq[free] = np.linalg.solve(kkt, rhs)[:m]
            push = free & ((at_lo & (dq < 0)) | (at_hi & (dq > 0)))
            if not push.any():
                break
            fixed |= push
        big = np.max(np.abs(dq))
        if big > 0.25:
            dq *= 0.25 / big
        alpha = 1.0
        while True:
            q_new = np.clip(q + alpha * dq, lo, hi)
            e_new = energy(q_new)
            if e_new <= e or alpha < 1e-6:
                break
            alpha *= 0.5
        step = np.max(np.abs(q_new - q))
        q, e = q_new, e_new
        if step < tol:
            break
    return q, it


# --- SUBJECT.toml and the drawing (the `pilotdyn model` command: pilotdyn.cli.commands.cmd_model) ---

def _toml_value(v) -> str:
    """Strings as they are, every number as a float (SUBJECT.toml's numbers are all real)."""
    return toml_value(v if isinstance(v, str) else np.asarray(v, dtype=float))


def subject_toml(placement: Placement) -> str:
    """Text of SUBJECT.toml (schema in ``docs/pilot.md``).

    ``[subject]``, ``[arm]``, ``[cockpit]`` and ``[cockpit.collective]`` follow the scenario
    schema (``docs/scenario.md``) exactly, so that the arm scenario can use them as they are:
    the arm cockpit derived from the placed pilot (:func:`pilotdyn.model.cockpit_full.arm_cockpit`).
    ``[pilot]`` holds the whole pilot: segments, placed coordinates and positions, the full
    cockpit.
    """
    from .cockpit_full import arm_cockpit, cockpit_tables

    pilot, subj = placement.pilot, placement.pilot.subject
    arm = arm_cockpit(placement)
    coll = cockpit_tables(placement.cockpit)["collective"]
    lines = ["# pilotdyn model: subject and placed configuration (schema: docs/pilot.md)", "",
             "[subject]", f'sex = "{subj.sex}"', f"height = {subj.height!r}", f"mass = {subj.body_mass!r}", "",
             "[arm]", f"grip_offset = {subj.grip_offset('left')!r}",
             f"grip_angle_deg = {round(float(np.rad2deg(placement.grip_angle)), 9)!r}", "",
             "[cockpit]", f"shoulder = {_toml_value(arm.shoulder)}", f"elbow_hint = {_toml_value(arm.elbow_hint)}", "",
             "[cockpit.collective]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in coll.items()]
    lines += ["", "[pilot]", f'source = "{subj.segments["left_hand"].source.split(",")[0]}"',
              f"total_mass = {subj.mass!r}", f"standing_height = {subj.standing_height!r}"]
    if subj.age is not None:
        lines.append(f"age = {subj.age!r}")
    lines += ["", "[pilot.coordinates]  # placed pose: rad (root_t*: m), seat frame"]
    lines += [f"{n} = {float(v)!r}" for n, v in zip(pilot.coordinates, placement.q)]
    lines += ["", "[pilot.positions]  # placed body origins (joint centres) and points, m, seat frame"]
    lines += [f"{n} = {_toml_value(v)}" for n, v in placement.positions.items()]
    for body, seg in subj.segments.items():
        lines += ["", f"[pilot.segments.{body}]", f"length = {seg.length!r}", f"mass = {seg.mass!r}",
                  f"com = {_toml_value(seg.com)}", f"inertia = {_toml_value(seg.inertia)}",
                  f"source = {_toml_value(seg.source)}"]
    for table, values in cockpit_tables(placement.cockpit).items():
        lines += ["", f"[pilot.cockpit.{table}]"] + [f"{k} = {_toml_value(v)}" for k, v in values.items()]
    return "\n".join(lines) + "\n"


def plot_placement(placement: Placement, path) -> None:
    """Figure as Figs. 1-2: joints and centres of mass as spheres, segments, seat and sticks;
    side view and front view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .pilot import JOINTS

    pilot, ck, pos = placement.pilot, placement.cockpit, placement.positions
    coms = pilot.centres_of_mass(placement.q)
    fig, axes = plt.subplots(1, 2, figsize=(11, 6))
    seat_pts = np.array([[0.0, 0.0, 0.0], [0.45 * np.cos(ck.seat.pan_angle), 0.0, 0.45 * np.sin(ck.seat.pan_angle)]])
    back_pts = np.array([[0.0, 0.0, 0.0], [-0.65 * np.sin(ck.seat.backrest_angle), 0.0, 0.65 * np.cos(ck.seat.backrest_angle)]])
    coll = np.array([ck.collective.hinge, ck.collective.handle_point])
    cyc = np.array([ck.cyclic.pivot, ck.cyclic.grip])
    segs = [(pos[parent], pos[child]) for _, parent, child, _ in JOINTS]
    segs += [(pos["head"], pos["vertex"])] + [(pos[f"{s}_hand"], pos[f"{s}_met3"]) for s in ("left", "right")]
    segs += [(pos[f"{s}_heel"], pos[f"{s}_toe"]) for s in ("left", "right")]
    for ax, (i, j, title) in zip(axes, ((0, 2, "side view (X forward, Z up)"), (1, 2, "front view (Y left, Z up)"))):
        for a, b in segs:
            ax.plot([a[i], b[i]], [a[j], b[j]], color="0.3", lw=2)
        joints = np.array([pos[child] for _, _, child, _ in JOINTS])
        ax.scatter(joints[:, i], joints[:, j], s=60, color="tab:green", zorder=3, label="joints")
        c = np.array(list(coms.values()))
        ax.scatter(c[:, i], c[:, j], s=25, color="tab:blue", zorder=4, label="centres of mass")
        if i == 0:
            ax.plot(seat_pts[:, 0], seat_pts[:, 2], color="tab:brown", lw=4, label="seat pan, backrest")
            ax.plot(back_pts[:, 0], back_pts[:, 2], color="tab:brown", lw=4)
        ax.plot(coll[:, i], coll[:, j], color="tab:red", lw=3, label="collective")
        ax.plot(cyc[:, i], cyc[:, j], color="tab:orange", lw=3, label="cyclic")
        ped = np.array([ck.pedals.left, ck.pedals.right])
        ax.scatter(ped[:, i], ped[:, j], marker="s", s=50, color="tab:purple", label="pedals")
        ax.set_aspect("equal")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="lower left", fontsize=8)
    s = pilot.subject
    fig.suptitle(f"pilot placed in the cockpit: {s.sex}, {s.height:.2f} m, {s.body_mass:.1f} kg (seat frame, m)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
