"""The vectorised kinematics against Pinocchio, configuration by configuration."""

import numpy as np
import pinocchio as pin
import pytest

from pilotdyn.io.scenario import load_preset
from pilotdyn.model.kinematics import BatchKinematics, closure_residual, log3
from pilotdyn.model.sensors import add_imu_frames


@pytest.fixture(scope="module")
def setup():
    s = load_preset("table6")
    mech = s.model.build_mechanism()
    fids = add_imu_frames(mech, s.model.mounts)
    return mech, fids


def test_batch_kinematics_match_pinocchio(setup):
    mech, fids = setup
    kin = BatchKinematics(mech)
    model = mech.model
    data = model.createData()
    cdata = mech.constraint.createData()
    rng = np.random.default_rng(1)
    Q = mech.q0() + 0.3 * rng.standard_normal((7, 8))   # far from the closure: a real residual
    V = rng.standard_normal((7, 8))
    pl = kin.placements(Q)
    phi, C = kin.closure(pl)
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for k in range(Q.shape[0]):
        pin.forwardKinematics(model, data, Q[k], V[k], np.zeros(8))
        pin.computeJointJacobians(model, data, Q[k])
        pin.updateFramePlacements(model, data)
        mech.constraint.calc(model, data, cdata)
        assert np.allclose(phi[k], -pin.log6(cdata.c1Mc2).vector, rtol=0, atol=1e-14)
        assert np.allclose(C[k], mech.constraint.jacobian(model, data, cdata), rtol=0, atol=1e-14)
        for fid in fids.values():
            joint, local = kin.frame(fid)
            R, p = kin.frame_placement(pl, joint, local)
            assert np.allclose(R[k], data.oMf[fid].rotation, rtol=0, atol=1e-14)
            assert np.allclose(p[k], data.oMf[fid].translation, rtol=0, atol=1e-14)
            J = kin.point_jacobian(pl, joint, p)
            assert np.allclose(J[k], pin.getFrameJacobian(model, data, fid, lwa), rtol=0, atol=1e-14)
            drift = kin.point_drift(pl, joint, p, V)
            ref = pin.getFrameClassicalAcceleration(model, data, fid, lwa).linear
            assert np.allclose(drift[k], ref, rtol=0, atol=1e-13)


def test_logarithms_small_and_large_angles():
    rng = np.random.default_rng(2)
    w = rng.standard_normal((6, 3)) * np.array([1e-9, 1e-6, 1e-4, 1e-2, 0.5, 2.5])[:, None]
    R = np.array([pin.exp3(x) for x in w])
    p = rng.standard_normal((6, 3))
    got, theta = log3(R)
    assert np.allclose(got, w, rtol=1e-12, atol=1e-17)
    assert np.allclose(theta, np.linalg.norm(w, axis=1), rtol=1e-12)
    ref = np.array([pin.log6(pin.SE3(Ri, pi)).vector for Ri, pi in zip(R, p)])
    assert np.allclose(closure_residual(R, p), ref, rtol=1e-12, atol=1e-15)


def test_closure_residuals_of_many_configurations_match_pinocchio_per_sample():
    from pilotdyn.model.kinematics import closure_residuals

    mech = load_preset("table12-xyz").model.build_mechanism()
    q = np.random.default_rng(5).normal(scale=0.2, size=(40, mech.nq))
    data, cdata = mech.model.createData(), mech.constraint.createData()
    ref = np.array([mech.closure_residual(qi, data, cdata) for qi in q])
    assert np.abs(ref).max() > 1e-2
    np.testing.assert_allclose(closure_residuals(mech, q), ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(closure_residuals(mech, mech.q0()), 0.0, atol=1e-14)


def test_closure_drift_is_the_derivative_of_pinocchios_constraint_jacobian(setup):
    """J̇ q̇ of the grasp's weld against a Richardson-extrapolated central difference of
    Pinocchio's ``RigidConstraintModel.jacobian`` along q̇ (fourth order: within 1e-12 here)."""
    mech, _ = setup
    kin = BatchKinematics(mech)
    model, data, cdata = mech.model, mech.model.createData(), mech.constraint.createData()
    rng = np.random.default_rng(3)
    Q = mech.q0() + 0.3 * rng.standard_normal((5, 8))
    V = rng.standard_normal((5, 8))
    got = kin.closure_drift(kin.placements(Q), V)

    def jac(q):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        mech.constraint.calc(model, data, cdata)
        return mech.constraint.jacobian(model, data, cdata)

    for k in range(Q.shape[0]):
        def d(h):
            return (jac(Q[k] + h * V[k]) - jac(Q[k] - h * V[k])) @ V[k] / (2 * h)
        ref = (4 * d(5e-4) - d(1e-3)) / 3
        assert np.allclose(got[k], ref, rtol=0, atol=1e-11 * np.max(np.abs(ref)))
        # and not a vanishing term: the drift is of the order of |J| |q̇|^2
        assert np.max(np.abs(ref)) > 1e-2


def test_quaternions_of_kinematic_rotations_skip_the_checks_for_the_same_numbers(setup):
    """``quaternion_wxyz(orthonormal=True)`` (the IMU channels' path) gives bitwise the quaternions
    of scipy's checked conversion on rotations made by the kinematics, and q and R agree."""
    from scipy.spatial.transform import Rotation

    from pilotdyn.model.sensors import quaternion_wxyz

    mech, fids = setup
    kin = BatchKinematics(mech)
    rng = np.random.default_rng(5)
    pl = kin.placements(mech.q0() + 0.5 * rng.standard_normal((200, 8)))
    R, _ = kin.frame_placement(pl, *kin.frame(fids["forearm"]))
    fast = quaternion_wxyz(R, orthonormal=True)
    assert np.array_equal(fast, quaternion_wxyz(R))
    assert np.allclose(Rotation.from_quat(fast[:, [1, 2, 3, 0]]).as_matrix(), R, rtol=0, atol=1e-14)
