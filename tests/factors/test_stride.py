import gtsam
import numpy as np
import pytest

from legfg.factors.base import analytic_jacobians, linearize_numerically
from legfg.factors.stride import (
    foot_fixed_factor,
    foot_height_factor,
    foot_velocity_factor,
    foot_velocity_residual,
    foothold_factor,
    foothold_residual,
    nhc_factor,
    nhc_residual,
    odometer_bias_stride_factor,
    preintegrated_foothold_factor,
    preintegrated_foothold_noise,
    preintegrated_foothold_residual,
    preintegrated_nhc_factor,
    preintegrated_nhc_noise,
    preintegrated_nhc_residual,
    slip_mode_foothold_factor,
    slip_mode_foothold_velocity_factor,
    slip_mode_preintegrated_foothold_factor,
    stride_factor,
    stride_increment_factor,
)


def _pose(rng, near_vertical=False):
    w = rng.normal(size=3) * (0.2 if near_vertical else 1.0)
    return gtsam.Pose3(gtsam.Rot3.Expmap(w), rng.normal(size=3))


def test_stride_jacobians_and_zero_error():
    rng = np.random.default_rng(0)
    for n in range(25):
        Ti, Tj = _pose(rng), _pose(rng)
        if n == 0:  # nearly the same place: a tiny stride
            Tj = gtsam.Pose3(Tj.rotation(), Ti.translation() + [1e-4, 2e-4, 0.3])
        d = np.hypot(*(Tj.translation() - Ti.translation())[:2])
        v = gtsam.Values()
        v.insert(1, Ti)
        v.insert(2, Tj)
        f = stride_factor(1, 2, d, 0.01)
        assert abs(f.unwhitenedError(v)[0]) < 1e-12  # noise-free: zero error
        f = stride_factor(1, 2, 0.7 * d, 0.01)
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v, 1e-7)):
            np.testing.assert_allclose(a, b, atol=1e-5)


def test_nhc_jacobians_and_zero_error():
    rng = np.random.default_rng(1)
    for n in range(25):
        T = _pose(rng, near_vertical=n % 2 == 0)
        v = gtsam.Values()
        v.insert(1, T)
        v.insert(2, rng.normal(size=3) * (1e-6 if n == 3 else 1.0))  # incl. standing still
        f = nhc_factor(1, 2, 0.05, 0.1)
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v)):
            np.testing.assert_allclose(a, b, atol=1e-6)
        forward = gtsam.Values()
        forward.insert(1, T)
        forward.insert(2, T.rotation().matrix() @ [0.4, 0, 0])  # moving along body x
        np.testing.assert_allclose(f.unwhitenedError(forward), 0, atol=1e-12)


def test_stride_increment_jacobians_and_zero_error():
    rng = np.random.default_rng(2)
    for n in range(25):
        Ti = _pose(rng, near_vertical=True)
        turn = rng.uniform(-1.0, 1.0) if n else np.pi - 1e-3  # incl. across the +-pi wrap
        yaw_i = np.arctan2(Ti.rotation().matrix()[1, 0], Ti.rotation().matrix()[0, 0])
        phi = yaw_i + turn / 2
        length = rng.uniform(0.01, 0.2)
        # the end pose: turned by `turn` about the world z axis, moved along the mean heading
        Rj = gtsam.Rot3.Rz(turn).compose(Ti.rotation())
        tj = Ti.translation() + length * np.array([np.cos(phi), np.sin(phi), 0.0]) + [0, 0, 0.01]
        Tj = gtsam.Pose3(Rj, tj)
        v = gtsam.Values()
        v.insert(1, Ti)
        v.insert(2, Tj)
        f = stride_increment_factor(1, 2, length, 0.01, 0.01)
        np.testing.assert_allclose(f.unwhitenedError(v), 0, atol=1e-12)
        f = stride_increment_factor(1, 2, 0.5 * length, 0.01, 0.01)
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v, 1e-7)):
            np.testing.assert_allclose(a, b, atol=1e-6)


def test_stride_increment_with_a_sideways_reading():
    """A body that crabs: moved ``length`` along its mean heading and ``side`` across it.
    The factor reading ``[length, side]`` has zero error there, the odometers' training
    target (:func:`increment_in_heading_frame` of the displacement) is that reading, the
    sideways reading shifts only the second component, and the Jacobians are right."""
    from legfg.filters.legged_odometer import increment_in_heading_frame

    rng = np.random.default_rng(12)
    for n in range(24):
        Ti = _pose(rng, near_vertical=True)
        turn = rng.uniform(-1.0, 1.0) if n else -np.pi + 1e-3  # incl. across the +-pi wrap
        yaw_i = np.arctan2(Ti.rotation().matrix()[1, 0], Ti.rotation().matrix()[0, 0])
        phi = yaw_i + turn / 2
        length, side = rng.uniform(0.01, 0.2), rng.uniform(-0.02, 0.02)
        u, w = np.array([np.cos(phi), np.sin(phi), 0.0]), np.array([-np.sin(phi), np.cos(phi), 0])
        Tj = gtsam.Pose3(gtsam.Rot3.Rz(turn).compose(Ti.rotation()),
                         Ti.translation() + length * u + side * w + [0, 0, 0.02])
        v = gtsam.Values()
        v.insert(1, Ti)
        v.insert(2, Tj)
        f = stride_increment_factor(1, 2, length, 0.01, 0.01, lateral=side)
        np.testing.assert_allclose(f.unwhitenedError(v), 0, atol=1e-12)
        yaw_j = np.arctan2(Tj.rotation().matrix()[1, 0], Tj.rotation().matrix()[0, 0])
        d = (Tj.translation() - Ti.translation())[:2]
        np.testing.assert_allclose(increment_in_heading_frame(d, yaw_i, yaw_j),
                                   [length, side], atol=1e-12)
        seed001 = stride_increment_factor(1, 2, length, 0.01, 0.01)
        np.testing.assert_allclose(seed001.unwhitenedError(v), [0.0, side], atol=1e-12)
        f = stride_increment_factor(1, 2, 0.5 * length, 0.01, 0.01, lateral=-side)
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v, 1e-7)):
            np.testing.assert_allclose(a, b, atol=1e-6)


def test_odometer_bias_stride_jacobians_and_zero_error():
    """A reading ``b`` long of the true length: zero error at the bias ``b``, the plain
    factor's error at zero bias, Jacobians (the bias's too) against central differences,
    for the increment and the length-only forms."""
    rng = np.random.default_rng(8)
    for n in range(24):
        Ti = _pose(rng, near_vertical=True)
        turn = rng.uniform(-1.0, 1.0)
        yaw_i = np.arctan2(Ti.rotation().matrix()[1, 0], Ti.rotation().matrix()[0, 0])
        phi = yaw_i + turn / 2
        length = rng.uniform(0.01, 0.2) if n else 1e-4  # incl. a tiny stride
        Tj = gtsam.Pose3(gtsam.Rot3.Rz(turn).compose(Ti.rotation()),
                         Ti.translation() + length * np.array([np.cos(phi), np.sin(phi), 0.3]))
        bias = rng.normal(0.0, 0.01)
        lateral = None if n % 2 else 0.01
        v = gtsam.Values()
        v.insert(1, Ti)
        v.insert(2, Tj)
        v.insert(3, np.array([bias]))
        f = odometer_bias_stride_factor(1, 2, 3, length + bias, 0.01, lateral)
        np.testing.assert_allclose(f.unwhitenedError(v), 0, atol=1e-12)
        plain = (stride_factor(1, 2, 0.6 * length, 0.01) if lateral is None else
                 stride_increment_factor(1, 2, 0.6 * length, 0.01, 0.01))
        zero = gtsam.Values(v)
        zero.update(3, np.zeros(1))
        f = odometer_bias_stride_factor(1, 2, 3, 0.6 * length, 0.01, lateral)
        np.testing.assert_allclose(f.unwhitenedError(zero), plain.unwhitenedError(v),
                                   atol=1e-12)
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v, 1e-7)):
            np.testing.assert_allclose(a, b, atol=1e-6)


def test_foot_fixed_jacobians_and_zero_error():
    rng = np.random.default_rng(3)
    noise = gtsam.noiseModel.Isotropic.Sigma(3, 0.01)
    for n in range(25):
        Ti, Tj = _pose(rng), _pose(rng, near_vertical=n % 2 == 0)
        foot = rng.normal(size=3)  # a world foothold
        fi = Ti.transformTo(foot)
        fj = Tj.transformTo(foot) if n != 4 else np.zeros(3)  # incl. a foot at the origin
        v = gtsam.Values()
        v.insert(1, Ti)
        v.insert(2, Tj)
        f = foot_fixed_factor(1, 2, fi, fj, noise)
        if n != 4:
            np.testing.assert_allclose(f.unwhitenedError(v), 0, atol=1e-12)
        f = foot_fixed_factor(1, 2, fi + 0.1, fj, noise)
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v)):
            np.testing.assert_allclose(a, b, atol=1e-6)


def test_foot_height_jacobian_and_zero_error():
    rng = np.random.default_rng(4)
    for n in range(25):
        T = _pose(rng, near_vertical=n % 2 == 0)
        foot = rng.normal(size=3)
        v = gtsam.Values()
        v.insert(1, T)
        f = foot_height_factor(1, foot, float(T.transformFrom(foot)[2]), 0.02)
        np.testing.assert_allclose(f.unwhitenedError(v), 0, atol=1e-12)
        f = foot_height_factor(1, foot, 0.3, 0.02)
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v)):
            np.testing.assert_allclose(a, b, atol=1e-6)


def test_foothold_jacobians_and_zero_error():
    rng = np.random.default_rng(5)
    noise = gtsam.noiseModel.Isotropic.Sigma(3, 0.01)
    for n in range(25):
        T = _pose(rng, near_vertical=n % 2 == 0)
        F = rng.normal(size=3)
        v = gtsam.Values()
        v.insert(1, T)
        v.insert(2, F)
        f = foothold_factor(1, 2, T.transformTo(F), noise)
        np.testing.assert_allclose(f.unwhitenedError(v), 0, atol=1e-12)
        f = foothold_factor(1, 2, rng.normal(size=3), noise)
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v)):
            np.testing.assert_allclose(a, b, atol=1e-6)


def _pim(rng, n=8, dt=0.01):
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(9.81)
    p.setAccelerometerCovariance(np.eye(3) * 1e-4)
    p.setGyroscopeCovariance(np.eye(3) * 1e-6)
    p.setIntegrationCovariance(np.eye(3) * 1e-8)
    bias = gtsam.imuBias.ConstantBias(rng.normal(0, 0.1, 3), rng.normal(0, 0.01, 3))
    pim = gtsam.PreintegratedCombinedMeasurements(p, bias)
    for _ in range(n):
        pim.integrateMeasurement(rng.normal(size=3) + [0, 0, 9.81], rng.normal(size=3), dt)
    return p, bias, pim


def test_preintegrated_foothold_is_gtsams_predicted_pose_and_has_its_jacobians():
    rng = np.random.default_rng(7)
    noise = gtsam.noiseModel.Isotropic.Sigma(3, 0.01)
    for n in range(25):
        params, bias, pim = _pim(rng, n=1 + n % 9)
        T = _pose(rng, near_vertical=n % 2 == 0)
        vel = rng.normal(size=3)
        dt, dR, dp = pim.deltaTij(), pim.deltaRij().matrix(), np.asarray(pim.deltaPij())
        g = np.asarray(params.n_gravity)
        foot = rng.normal(0, 0.3, 3)
        # zero error at the foothold the pose gtsam predicts at t_k + dt sees the foot at
        F = pim.predict(gtsam.NavState(T, vel), bias).pose().transformFrom(foot)
        v = gtsam.Values()
        v.insert(1, T)
        v.insert(2, vel)
        v.insert(3, F)
        f = preintegrated_foothold_factor(1, 2, 3, foot, dt, dR, dp, g, noise)
        np.testing.assert_allclose(f.unwhitenedError(v), 0, atol=1e-12)
        v.update(3, F + rng.normal(0, 0.05, 3))
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v)):
            np.testing.assert_allclose(a, b, atol=1e-6)
    # no time since the keyframe: the plain foothold residual
    e0, J0 = preintegrated_foothold_residual(T, vel, F, foot, 0.0, np.eye(3), np.zeros(3), g)
    e1, J1 = foothold_residual(T, F, foot)
    np.testing.assert_allclose(e0, e1, atol=1e-14)
    np.testing.assert_allclose(J0[0], J1[0], atol=1e-14)
    np.testing.assert_allclose(J0[1], 0)


def test_preintegrated_foothold_noise_is_the_residuals_covariance():
    """The noise's preintegration part equals the sample covariance of the residual under
    perturbations of the preintegrated rotation and position drawn from that block."""
    rng = np.random.default_rng(8)
    T, F, vel, foot = _pose(rng), rng.normal(size=3), rng.normal(size=3), rng.normal(0, 0.3, 3)
    dR, dp, dt = gtsam.Rot3.Expmap(rng.normal(0, 0.3, 3)).matrix(), rng.normal(0, 0.1, 3), 0.05
    A = rng.normal(size=(6, 6)) * 1e-3
    cov = A @ A.T
    S = preintegrated_foothold_noise(0.0, T.rotation().matrix(), dR, foot, cov)
    g = np.array([0, 0, -9.81])
    e0, _ = preintegrated_foothold_residual(T, vel, F, foot, dt, dR, dp, g)
    d = rng.multivariate_normal(np.zeros(6), cov, 20000)
    es = np.array([preintegrated_foothold_residual(
        T, vel, F, foot, dt, dR @ gtsam.Rot3.Expmap(x[:3]).matrix(), dp + x[3:], g)[0]
        for x in d]) - e0
    np.testing.assert_allclose(np.cov(es.T), S, atol=0.02 * np.abs(S).max())
    np.testing.assert_allclose(preintegrated_foothold_noise(0.01, T.rotation().matrix(), dR,
                                                            foot, cov) - S,
                               np.eye(3) * 1e-4, atol=1e-15)


def test_preintegrated_foothold_noise_reads_gtsams_preintegration_covariance():
    """With gtsam's own preintMeasCov: the residual's spread over noisy re-integrations of
    the same IMU samples (white noise of the params' densities) is the noise's."""
    rng = np.random.default_rng(10)
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(9.81)
    ca, cg, dt, n = 4e-3, 4e-4, 0.01, 8
    p.setAccelerometerCovariance(np.eye(3) * ca)
    p.setGyroscopeCovariance(np.eye(3) * cg)
    p.setIntegrationCovariance(np.eye(3) * 1e-12)
    p.setBiasAccCovariance(np.eye(3) * 1e-12)
    p.setBiasOmegaCovariance(np.eye(3) * 1e-12)
    bias = gtsam.imuBias.ConstantBias()
    acc = rng.normal(size=(n, 3)) + [0, 0, 9.81]
    gyr = rng.normal(size=(n, 3))
    T, F, vel, foot = _pose(rng), rng.normal(size=3), rng.normal(size=3), rng.normal(0, 0.3, 3)
    g = np.asarray(p.n_gravity)

    def residual(noise_a, noise_g):
        pim = gtsam.PreintegratedCombinedMeasurements(p, bias)
        for a, w, na, ng in zip(acc, gyr, noise_a, noise_g):
            pim.integrateMeasurement(a + na, w + ng, dt)
        e, _ = preintegrated_foothold_residual(T, vel, F, foot, pim.deltaTij(),
                                               pim.deltaRij().matrix(),
                                               np.asarray(pim.deltaPij()), g)
        return e, pim

    e0, pim = residual(np.zeros((n, 3)), np.zeros((n, 3)))
    S = preintegrated_foothold_noise(0.0, T.rotation().matrix(), pim.deltaRij().matrix(), foot,
                                     pim.preintMeasCov())
    es = np.array([residual(rng.normal(0, np.sqrt(ca / dt), (n, 3)),
                            rng.normal(0, np.sqrt(cg / dt), (n, 3)))[0] for _ in range(1500)])
    np.testing.assert_allclose(np.cov((es - e0).T), S, atol=0.08 * np.abs(S).max())


def test_preintegrated_nhc_is_the_constraint_at_gtsams_predicted_state():
    """Its error is :func:`nhc_residual` of the pose and velocity gtsam's preintegration
    predicts at ``t_k + dt`` from the keyframe's pose, velocity and bias (an independent
    computation, with gtsam's own first-order bias correction); analytic Jacobians
    (pose, velocity, bias) against central differences; with no time since the keyframe
    it is the plain constraint."""
    rng = np.random.default_rng(11)
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.05, 0.1]))
    for n in range(25):
        params, bias0, pim = _pim(rng, n=1 + n % 9)
        T = _pose(rng, near_vertical=n % 2 == 0)
        vel = rng.normal(size=3) * (1e-6 if n == 3 else 1.0)  # incl. standing still
        db = np.zeros(6) if n == 4 else np.concatenate([rng.normal(0, 0.05, 3),
                                                         rng.normal(0, 0.02, 3)])
        bias = gtsam.imuBias.ConstantBias(bias0.accelerometer() + db[:3],
                                          bias0.gyroscope() + db[3:])
        nav = pim.predict(gtsam.NavState(T, vel), bias)
        e_ref, _ = nhc_residual(nav.pose(), nav.velocity())
        v = gtsam.Values()
        v.insert(1, T)
        v.insert(2, vel)
        v.insert(3, bias)
        f = preintegrated_nhc_factor(1, 2, 3, pim, np.asarray(params.n_gravity), noise)
        # gtsam corrects its tangent-space increments, the factor deltaRij and deltaVij:
        # the same to first order in the bias change
        np.testing.assert_allclose(f.unwhitenedError(v), e_ref, atol=1e-10 if n == 4 else 1e-7)
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v)):
            np.testing.assert_allclose(a, b, atol=1e-6)
    g = np.asarray(params.n_gravity)
    e0, J0 = preintegrated_nhc_residual(T, vel, 0.0, np.eye(3), np.zeros(3), g)
    e1, J1 = nhc_residual(T, vel)
    np.testing.assert_allclose(e0, e1, atol=1e-14)
    for a, b in zip(J0, J1):
        np.testing.assert_allclose(a, b, atol=1e-14)
    np.testing.assert_allclose(J0[2], 0)


def test_preintegrated_nhc_noise_reads_gtsams_preintegration_covariance():
    """The residual's spread over noisy re-integrations of the same IMU samples (white
    noise of the params' densities) is the noise's preintegration part; the constraint's
    sigmas add on the diagonal.  Anisotropic noise and a rotation of about a radian, so
    that a wrong frame or a missing right Jacobian shows."""
    rng = np.random.default_rng(12)
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(9.81)
    ca, cg, dt, n = np.diag([2e-2, 1e-3, 4e-3]), np.diag([4e-3, 1e-4, 2e-3]), 0.01, 15
    p.setAccelerometerCovariance(ca)
    p.setGyroscopeCovariance(cg)
    p.setIntegrationCovariance(np.eye(3) * 1e-12)
    p.setBiasAccCovariance(np.eye(3) * 1e-12)
    p.setBiasOmegaCovariance(np.eye(3) * 1e-12)
    bias = gtsam.imuBias.ConstantBias()
    acc = rng.normal(size=(n, 3)) + [0, 0, 9.81]
    gyr = rng.normal(size=(n, 3)) + [4.0, 0.0, 6.0]
    T, vel = _pose(rng), rng.normal(size=3)
    g = np.asarray(p.n_gravity)

    def residual(noise_a, noise_g):
        pim = gtsam.PreintegratedCombinedMeasurements(p, bias)
        for a, w, na, ng in zip(acc, gyr, noise_a, noise_g):
            pim.integrateMeasurement(a + na, w + ng, dt)
        e, _ = preintegrated_nhc_residual(T, vel, pim.deltaTij(), pim.deltaRij().matrix(),
                                          np.asarray(pim.deltaVij()), g)
        return e, pim

    e0, pim = residual(np.zeros((n, 3)), np.zeros((n, 3)))
    assert np.linalg.norm(gtsam.Rot3.Logmap(pim.deltaRij())) > 0.9
    args = (T, vel, pim.deltaTij(), pim.deltaRij().matrix(), np.asarray(pim.deltaVij()), g,
            pim.preintMeasCov())
    S = preintegrated_nhc_noise(0.0, 0.0, *args)
    sa, sg = np.sqrt(np.diag(ca) / dt), np.sqrt(np.diag(cg) / dt)
    es = np.array([residual(rng.normal(0, sa, (n, 3)), rng.normal(0, sg, (n, 3)))[0]
                   for _ in range(3000)])
    np.testing.assert_allclose(np.cov((es - e0).T), S, rtol=0.07, atol=0.03 * np.abs(S).max())
    np.testing.assert_allclose(preintegrated_nhc_noise(0.05, 0.1, *args) - S,
                               np.diag([0.05 ** 2, 0.1 ** 2]), atol=1e-15)


def test_slip_mode_foothold_picks_the_likelier_mode_and_has_its_jacobians():
    rng = np.random.default_rng(6)
    for n in range(20):
        T = _pose(rng)
        F = rng.normal(size=3)
        foot = T.transformTo(F) + (rng.normal(0, 0.002, 3) if n % 2 else [0.08, 0, 0])
        v = gtsam.Values()
        v.insert(1, T)
        v.insert(2, F)
        f = slip_mode_foothold_factor(1, 2, foot, 0.01, 0.1, 0.2)
        e = np.asarray(f.unwhitenedError(v))
        r = T.transformFrom(foot) - F
        stuck = r / 0.01  # the stuck component's whitened residual
        if n % 2:  # a small residual: the stuck mode, no normalisation row
            np.testing.assert_allclose(e[:3], stuck)
        else:  # 8 cm off: the slipping mode, its larger sigma and its constant
            np.testing.assert_allclose(e[:3], r / 0.1)
            assert e[3] > 0
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v)):
            np.testing.assert_allclose(a, b, atol=1e-5)


def test_slip_mode_preintegrated_foothold_is_the_mixture_of_its_residual():
    rng = np.random.default_rng(9)
    for n in range(20):
        params, bias, pim = _pim(rng, n=1 + n % 7)
        T, vel, foot = _pose(rng), rng.normal(size=3), rng.normal(0, 0.3, 3)
        dt, dR, dp = pim.deltaTij(), pim.deltaRij().matrix(), np.asarray(pim.deltaPij())
        g = np.asarray(params.n_gravity)
        F = pim.predict(gtsam.NavState(T, vel), bias).pose().transformFrom(foot)
        F = F + (rng.normal(0, 0.002, 3) if n % 2 else np.array([0.08, 0, 0]))
        C = preintegrated_foothold_noise(0.0, T.rotation().matrix(), dR, foot,
                                         np.asarray(pim.preintMeasCov())[:6, :6])
        v = gtsam.Values()
        v.insert(1, T)
        v.insert(2, vel)
        v.insert(3, F)
        f = slip_mode_preintegrated_foothold_factor(1, 2, 3, foot, dt, dR, dp, g, C, 0.01,
                                                    0.1, 0.2)
        e = np.asarray(f.unwhitenedError(v))
        r, _ = preintegrated_foothold_residual(T, vel, F, foot, dt, dR, dp, g)
        sigma = 0.01 if n % 2 else 0.1  # stuck when close, slipping when 8 cm off
        L = np.linalg.cholesky(np.eye(3) * sigma ** 2 + C)
        np.testing.assert_allclose(e[:3], np.linalg.solve(L, r), rtol=1e-9, atol=1e-12)
        assert (e[3] == 0) == bool(n % 2)
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v)):
            np.testing.assert_allclose(a, b, atol=1e-5)


def _still_foot(rng, T, v, omega):
    """A foot fixed in the world seen from a body moving at ``v`` (world) and ``omega``
    (body): its body-frame position and velocity, ``df/dt = -omega x f - R^T v``."""
    f = rng.normal(0, 0.2, 3)
    return f, -np.cross(omega, f) - T.rotation().matrix().T @ v


def test_foot_velocity_is_zero_for_a_still_foot_and_has_its_jacobians():
    rng = np.random.default_rng(11)
    noise = gtsam.noiseModel.Isotropic.Sigma(3, 0.01)
    for _ in range(25):
        T, vel, w = _pose(rng), rng.normal(size=3), rng.normal(size=3)
        foot, fdot = _still_foot(rng, T, vel, w)
        # the residual is the world velocity of the foot: a finite difference of its
        # world position under the body's motion over a short dt
        e, _ = foot_velocity_residual(T, vel, foot, fdot + [0.1, 0.0, 0.0], w)
        np.testing.assert_allclose(e, T.rotation().matrix() @ [0.1, 0.0, 0.0], atol=1e-12)
        dt = 1e-6
        T2 = gtsam.Pose3(gtsam.Rot3(T.rotation().matrix() @ gtsam.Rot3.Expmap(w * dt).matrix()),
                         T.translation() + vel * dt)
        slide = rng.normal(size=3)
        moved = (T2.transformFrom(foot + (fdot + slide) * dt) - T.transformFrom(foot)) / dt
        e, _ = foot_velocity_residual(T, vel, foot, fdot + slide, w)
        np.testing.assert_allclose(e, moved, atol=1e-4)
        v = gtsam.Values()
        v.insert(1, T)
        v.insert(2, vel)
        f = foot_velocity_factor(1, 2, foot, fdot, w, noise)
        np.testing.assert_allclose(f.unwhitenedError(v), 0, atol=1e-12)
        f = foot_velocity_factor(1, 2, foot, rng.normal(size=3), w, noise)
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v)):
            np.testing.assert_allclose(a, b, atol=1e-6)


def test_rolling_foot_contact_point_velocity_and_jacobians():
    """A round foot: the residual with ``radius`` and ``foot_rate`` is the world velocity
    of the material point touching the ground (a finite difference of that point under
    the body's and the foot's rotation), zero for a foot that rolls without sliding --
    whose centre moves, which the centre's residual (radius 0) reads as a slide."""
    rng = np.random.default_rng(13)
    noise = gtsam.noiseModel.Isotropic.Sigma(3, 0.01)
    r, ez = 0.008, np.array([0.0, 0.0, 1.0])
    for _ in range(25):
        T, vel, w, wf = _pose(rng), rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        R = T.rotation().matrix()
        foot, fdot = rng.normal(0, 0.2, 3), rng.normal(size=3)
        dt = 1e-6
        R2 = R @ gtsam.Rot3.Expmap(w * dt).matrix()
        p2 = T.translation() + vel * dt
        turn = R2 @ gtsam.Rot3.Expmap(wf * dt).matrix() @ R.T  # the foot's world rotation
        start = T.transformFrom(foot) - r * ez  # the material point: centre + its offset
        end = p2 + R2 @ (foot + fdot * dt) + turn @ (-r * ez)
        e, _ = foot_velocity_residual(T, vel, foot, fdot, w, wf, r)
        np.testing.assert_allclose(e, (end - start) / dt, atol=1e-4)
        # rolling without sliding: the contact point is still, the centre is not
        roll = -np.cross(w, foot) - R.T @ vel - R.T @ (r * np.cross(ez, R @ (w + wf)))
        np.testing.assert_allclose(foot_velocity_residual(T, vel, foot, roll, w, wf, r)[0], 0,
                                   atol=1e-12)
        centre, _ = foot_velocity_residual(T, vel, foot, roll, w)
        np.testing.assert_allclose(centre, -r * np.cross(ez, R @ (w + wf)), atol=1e-12)
        v = gtsam.Values()
        v.insert(1, T)
        v.insert(2, vel)
        f = foot_velocity_factor(1, 2, foot, fdot, w, noise, foot_rate=wf, radius=r)
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v)):
            np.testing.assert_allclose(a, b, atol=1e-6)
        F = T.transformFrom(foot) + rng.normal(0, 0.002, 3)
        v.insert(3, F)
        f = slip_mode_foothold_velocity_factor(1, 3, 2, foot, fdot, w, 0.01, 0.1, 0.02, 0.5, 0.2,
                                               foot_rate=wf, radius=r)
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v)):
            np.testing.assert_allclose(a, b, atol=1e-5)


def test_slip_mode_foothold_velocity_picks_one_mode_for_both_readings():
    """A stuck foot (both residuals small) is in the stuck mode; a foot that slides at
    0.3 m/s is in the slipping mode from its velocity alone, before its foothold has
    moved; the whitened error is each block over its mode's sigma."""
    rng = np.random.default_rng(12)
    for n in range(20):
        T, vel, w = _pose(rng), rng.normal(size=3), rng.normal(size=3)
        foot, fdot = _still_foot(rng, T, vel, w)
        F = T.transformFrom(foot) + rng.normal(0, 0.002, 3)
        sliding = n % 2 == 0
        fv = fdot + (T.rotation().matrix().T @ [0.3, 0, 0] if sliding
                     else rng.normal(0, 0.005, 3))
        v = gtsam.Values()
        v.insert(1, T)
        v.insert(2, F)
        v.insert(3, vel)
        f = slip_mode_foothold_velocity_factor(1, 2, 3, foot, fv, w, 0.01, 0.1, 0.02, 0.5, 0.2)
        e = np.asarray(f.unwhitenedError(v))
        r = np.r_[T.transformFrom(foot) - F, foot_velocity_residual(T, vel, foot, fv, w)[0]]
        sig = np.r_[[0.1] * 3, [0.5] * 3] if sliding else np.r_[[0.01] * 3, [0.02] * 3]
        np.testing.assert_allclose(e[:6], r / sig, rtol=1e-9, atol=1e-12)
        assert (e[6] > 0) == sliding
        for a, b in zip(analytic_jacobians(f, v), linearize_numerically(f, v)):
            np.testing.assert_allclose(a, b, atol=1e-5)


def test_the_matched_velocity_sigma_puts_the_crossover_at_the_slip_speed():
    """At the matched stuck sigma a reading with a zero foothold residual and a foot
    moving at ``slip_speed`` (any direction) is even odds between the modes of
    ``slip_velocity_components``; 10 % slower favours stuck, 10 % faster slipping.
    Impossible settings are refused."""
    from legfg.errors import InvalidParameterError
    from legfg.factors.slip_mode import responsibilities
    from legfg.factors.stride import matched_velocity_sigma, slip_velocity_components

    rng = np.random.default_rng(5)
    for speed, s_slip_vel, s_stick, s_slip in ((0.05, 0.5, 0.01, 0.1), (0.2, 1.0, 0.02, 0.05),
                                              (0.01, 0.3, 0.005, 0.005)):
        s = matched_velocity_sigma(speed, s_slip_vel, s_stick, s_slip)
        assert 0 < s < speed
        comps = slip_velocity_components(s_stick, s_slip, s, s_slip_vel)
        for _ in range(5):
            u = rng.normal(size=3)
            u /= np.linalg.norm(u)
            post = [responsibilities(np.r_[np.zeros(3), k * speed * u], comps,
                                     [0.5, 0.5])[1] for k in (0.9, 1.0, 1.1)]
            assert post[0] < 0.5 < post[2] and abs(post[1] - 0.5) < 1e-6
    for args in ((0.0, 0.5, 0.01, 0.1), (0.05, 0.05, 0.01, 0.1), (0.05, 0.5, 0.1, 0.01),
                 (float("nan"), 0.5, 0.01, 0.1), (0.05, 0.5, -0.01, 0.1)):
        with pytest.raises(InvalidParameterError):
            matched_velocity_sigma(*args)


def test_tangential_slip_modes_ignore_the_vertical_velocity():
    """``tangential``: both modes give the velocity's vertical axis the stuck sigma, so the
    mode posterior does not move with a vertical velocity (it does without); the matched
    sigma for two axes puts the crossover of a horizontal residual at the slip speed,
    whatever the vertical one."""
    from legfg.factors.slip_mode import responsibilities
    from legfg.factors.stride import matched_velocity_sigma, slip_velocity_components

    s = matched_velocity_sigma(0.05, 0.5, 0.01, 0.1, tangential=True)
    assert matched_velocity_sigma(0.05, 0.5, 0.01, 0.1) < s < 0.05
    flat = slip_velocity_components(0.01, 0.1, s, 0.5, tangential=True)
    full = slip_velocity_components(0.01, 0.1, s, 0.5)
    for c in flat:
        assert np.isclose(c.cov[5, 5], s ** 2)
    assert np.isclose(full[1].cov[5, 5], 0.25) and np.isclose(flat[1].cov[3, 3], 0.25)
    rng = np.random.default_rng(8)
    for _ in range(5):
        u = np.r_[rng.normal(size=2), 0.0]
        u /= np.linalg.norm(u)
        for vz in (0.0, 0.02, -0.04):
            r = np.r_[np.zeros(3), 0.05 * u + [0.0, 0.0, vz]]
            assert abs(responsibilities(r, flat, [0.5, 0.5])[1] - 0.5) < 1e-6
        r = np.r_[np.zeros(3), 0.04 * u]
        p0 = responsibilities(r, full, [0.5, 0.5])[1]
        assert responsibilities(r + [0, 0, 0, 0, 0, 0.04], full, [0.5, 0.5])[1] > p0 + 0.1
