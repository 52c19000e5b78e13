import gtsam
import numpy as np

from legfg.models.rigid import (
    mean_heading,
    quat_to_rot,
    rot_to_quat,
    skew,
    so3_exp,
    so3_log,
    so3_right_jacobian,
    tilt_from_gravity,
    yaw_of,
    yaw_of_quats,
)


def test_against_gtsam():
    rng = np.random.default_rng(0)
    for w in [*rng.normal(size=(30, 3)), np.array([1e-10, 0, 0]), np.array([np.pi - 1e-7, 0, 0])]:
        R = so3_exp(w)
        np.testing.assert_allclose(R, gtsam.Rot3.Expmap(w).matrix(), atol=1e-12)
        np.testing.assert_allclose(so3_exp(so3_log(R)), R, atol=1e-8)  # acos near pi
        q = gtsam.Rot3(R).toQuaternion()
        want = np.array([q.w(), q.x(), q.y(), q.z()]) * (1 if q.w() >= 0 else -1)
        np.testing.assert_allclose(rot_to_quat(R), want, atol=1e-9)
        np.testing.assert_allclose(quat_to_rot(rot_to_quat(R)), R, atol=1e-12)
        v = rng.normal(size=3)
        np.testing.assert_allclose(skew(w) @ v, np.cross(w, v))


def test_static_alignment_inverts_gravity():
    rng = np.random.default_rng(1)
    for _ in range(20):
        roll, pitch, yaw = rng.uniform(-1.2, 1.2, 3)
        R = gtsam.Rot3.Ypr(yaw, pitch, roll).matrix()
        f = R.T @ [0, 0, 9.81]
        np.testing.assert_allclose(tilt_from_gravity(f, yaw_of(R)), R, atol=1e-12)


def test_yaw_of_quaternions_and_the_mean_heading():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    np.testing.assert_allclose(yaw_of_quats(q), [yaw_of(quat_to_rot(x)) for x in q],
                               atol=1e-12)
    np.testing.assert_allclose(mean_heading(0.2, 0.6), 0.4)
    # the shorter way round: across +-pi, not through 0
    np.testing.assert_allclose(abs(np.angle(np.exp(1j * mean_heading(3.1, -3.1)))), np.pi,
                               atol=1e-12)


def test_so3_right_jacobian_is_the_derivative_of_exp():
    """``exp(w + d) = exp(w) exp(J_r(w) d)``: central differences through so3_log, at
    random rotations, a small one and zero."""
    rng = np.random.default_rng(3)
    h = 1e-6
    for w in [rng.normal(size=3) for _ in range(10)] + [np.full(3, 1e-7), np.zeros(3)]:
        J = np.column_stack([
            (so3_log(so3_exp(w).T @ so3_exp(w + h * e))
             - so3_log(so3_exp(w).T @ so3_exp(w - h * e))) / (2 * h) for e in np.eye(3)])
        np.testing.assert_allclose(so3_right_jacobian(w), J, atol=1e-7)


def test_to_body_frame_is_the_transposed_rotation_of_each_sample():
    from legfg.models.rigid import quat_to_rot, to_body_frame

    rng = np.random.default_rng(5)
    q = rng.normal(size=(50, 4)) * 3.0  # not unit: normalised as quat_to_rot does
    v = rng.normal(size=(50, 3))
    want = np.array([quat_to_rot(a).T @ b for a, b in zip(q, v)])
    np.testing.assert_allclose(to_body_frame(q, v), want, atol=1e-12)
