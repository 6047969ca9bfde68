"""The compiled Gauss-Newton of the reconstruction (Eq. 9) against the NumPy path and the truth."""

import numpy as np
import pytest
from conftest import mechanism_of, short

from pilotdyn.errors import ReconstructionError
from pilotdyn.estimation import reconstruction_kernel
from pilotdyn.estimation.reconstruction import reconstruct
from pilotdyn.simulation.measurement import apply_measurement_noise
from pilotdyn.simulation.run import run_scenario
from pilotdyn.studies.noise_study import noise_weights


@pytest.fixture(scope="module")
def table6():
    s = short("table6", duration=3.0)
    exp = run_scenario(s, progress=False)
    noisy = apply_measurement_noise(exp, "high", 3)
    return mechanism_of(s), exp, noisy, noise_weights(noisy, "high")


def _both(mech, exp, weights):
    g = exp.truth.gravity
    return (reconstruct(mech, exp, weights=weights, gravity=g, progress=False, engine="compiled"),
            reconstruct(mech, exp, weights=weights, gravity=g, progress=False, engine="numpy"))


def test_compiled_reconstruction_is_the_numpy_one_noise_free_and_noisy(table6):
    mech, exp, noisy, weights = table6
    for e, w in ((exp, None), (noisy, weights)):
        a, b = _both(mech, e, w)
        assert np.max(np.abs(a.q - b.q)) < 1e-12                          # rad
        assert np.max(np.abs(a.v - b.v)) < 1e-12 * max(1.0, np.max(np.abs(b.v)))
        assert np.max(np.abs(a.a - b.a)) < 1e-12 * max(1.0, np.max(np.abs(b.a)))
        for key in b.fit_rms:
            assert a.fit_rms[key] == pytest.approx(b.fit_rms[key], rel=1e-9, abs=1e-15)
    a, _ = _both(mech, exp, None)
    assert np.max(np.abs(a.q - exp.truth.q)) < 1e-9                       # noise-free: the truth
    # the noisy record is not the truth: the kernel does solve the weighted problem
    a, _ = _both(mech, noisy, weights)
    assert np.max(np.abs(a.q - exp.truth.q)) > 1e-6


def test_the_kernel_stops_each_sample_after_a_step_below_the_tolerance(table6):
    """A few Gauss-Newton steps per sample (the vibration is small), and one step fewer
    allowed than a sample needs is reported, not returned as a solution."""
    from pilotdyn.estimation.reconstruction import _coordinate_weights
    from pilotdyn.estimation.reconstruction import ReconstructionWeights
    from pilotdyn.model.compiled import compiled_model
    from pilotdyn.model.kinematics import BatchKinematics
    from pilotdyn.model.sensors import add_imu_frames

    mech, _, noisy, _ = table6
    ids = add_imu_frames(mech, noisy.mounts)
    kin = BatchKinematics(mech)
    frames = [kin.frame(ids[name]) for name in ("upper_arm", "forearm")]
    coll = noisy.collective_angle
    start = np.tile(mech.q0(), (coll.size, 1))
    start[:, 7] = coll
    rel = np.concatenate([noisy.imus[k].position - noisy.seat_position for k in ("upper_arm", "forearm")], axis=1)
    from scipy.spatial.transform import Rotation
    rot = np.stack([Rotation.from_quat(noisy.imus[k].orientation[:, [1, 2, 3, 0]]).as_matrix()
                    for k in ("upper_arm", "forearm")])
    from scipy.linalg import qr
    piv = qr(mech.closure_jacobian(mech.q0()), pivoting=True)[2]
    split = (np.sort(piv[:6]), np.sort(piv[6:]))
    w = ReconstructionWeights()
    args = (compiled_model(mech), frames, start, coll, rel, rot, _coordinate_weights(w), w.joint_spring, 7, split)
    status, k, Q, its = reconstruction_kernel.solve_coordinates(*args)
    assert status == reconstruction_kernel.STATUS_OK and k == coll.size
    assert 2 <= its.min() and its.max() <= 6
    status, k, _, _ = reconstruction_kernel.solve_coordinates(*args, max_iter=int(its.min()) - 1)
    assert status == reconstruction_kernel.STATUS_NOT_CONVERGED and k == 0  # every sample needs them


def test_unsupported_or_failed_kernel_falls_back_to_numpy(table6, monkeypatch):
    from pilotdyn.model import compiled

    mech, _, noisy, weights = table6
    g = noisy.gravity
    ref = reconstruct(mech, noisy, weights=weights, gravity=g, progress=False, engine="numpy")
    # a kernel that gives up at the first sample: the NumPy path's result, not the kernel's
    monkeypatch.setattr(reconstruction_kernel, "solve_coordinates",
                        lambda *a, **k: (reconstruction_kernel.STATUS_SINGULAR, 0, np.zeros((1, 8)), None))
    got = reconstruct(mech, noisy, weights=weights, gravity=g, progress=False, engine="compiled")
    np.testing.assert_array_equal(got.q, ref.q)
    monkeypatch.undo()
    monkeypatch.setattr(compiled, "unsupported_reason", lambda m: "joint 'x' is a JointModelFreeFlyer")
    got = reconstruct(mech, noisy, weights=weights, gravity=g, progress=False)   # auto: NumPy
    np.testing.assert_array_equal(got.q, ref.q)
    with pytest.raises(ReconstructionError, match="cannot reconstruct this arm model: joint 'x'"):
        reconstruct(mech, noisy, weights=weights, gravity=g, progress=False, engine="compiled")
    with pytest.raises(ReconstructionError, match="engine must be"):
        reconstruct(mech, noisy, weights=weights, gravity=g, progress=False, engine="fast")


def test_pivoted_solve_matches_lapack():
    rng = np.random.default_rng(5)
    for _ in range(20):
        A = rng.standard_normal((6, 6))
        B = rng.standard_normal((6, 3))
        M = np.concatenate([A, B], axis=1)
        assert reconstruction_kernel._pivoted_solve(M, 6, 3)
        ref = np.linalg.solve(A, B)
        assert np.allclose(M[:, 6:], ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))
    A[:, 2] = 0.0
    assert not reconstruction_kernel._pivoted_solve(np.concatenate([A, B], axis=1), 6, 3)
