import dataclasses
import math

import numpy as np
import pytest

from legfg.errors import InvalidParameterError
from legfg.problems.quadruped import (
    FEET,
    GROUNDS,
    QuadrupedConfig,
    foot_path,
    foot_positions,
    foot_rates,
    foot_velocities,
    hip_targets,
    joint_targets,
    leg_ik,
    load,
    mjcf,
    simulate,
)

mujoco = pytest.importorskip("mujoco")
SHORT = QuadrupedConfig(duration=4.0, static_s=1.0)


@pytest.fixture(scope="module")
def run():
    return simulate(SHORT, np.random.default_rng(3))


def _random_legs(model, data, rng, dq=None):
    """Random joint angles (and velocities ``dq``, if given) and a random body attitude,
    then ``mj_forward``; returns the angles."""
    names = [f"{n}_{j}" for j in ("hip", "knee") for n in FEET]
    q = rng.uniform(-1.0, 1.0, 8)
    for i, name in enumerate(names):
        j = model.joint(name).id
        data.qpos[model.jnt_qposadr[j]] = q[i]
        if dq is not None:
            data.qvel[model.jnt_dofadr[j]] = dq[i]
    data.qpos[3:7] = rng.normal(size=4)
    data.qpos[3:7] /= np.linalg.norm(data.qpos[3:7])
    mujoco.mj_forward(model, data)
    return q


def test_forward_kinematics_matches_mujoco():
    cfg = QuadrupedConfig()
    model = mujoco.MjModel.from_xml_string(mjcf(cfg))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = _random_legs(model, data, rng)
        R = data.xmat[model.body("torso").id].reshape(3, 3)
        p = data.xpos[model.body("torso").id]
        want = np.array([R.T @ (data.geom_xpos[model.geom(f"{n}_foot").id] - p) for n in FEET])
        np.testing.assert_allclose(foot_positions(cfg, q), want, atol=1e-12)


def test_differential_kinematics_matches_mujoco():
    cfg = QuadrupedConfig()
    model = mujoco.MjModel.from_xml_string(mjcf(cfg))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    vel6 = np.zeros(6)
    for _ in range(20):
        dq = rng.normal(0.0, 3.0, 8)
        data.qvel[:] = 0.0  # the body at rest: the feet's velocity is the legs' own
        q = _random_legs(model, data, rng, dq)
        R = data.xmat[model.body("torso").id].reshape(3, 3)
        want = []
        for n in FEET:
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_GEOM,
                                     model.geom(f"{n}_foot").id, vel6, 0)
            want.append(R.T @ vel6[3:])
        np.testing.assert_allclose(foot_velocities(cfg, q, dq), want, atol=1e-12)
        rates = []
        for n in FEET:  # the shin (it carries the foot) turns with its hip and knee
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY,
                                     model.body(f"{n}_shin").id, vel6, 0)
            rates.append(R.T @ vel6[:3])
        np.testing.assert_allclose(foot_rates(dq), rates, atol=1e-12)
    with pytest.raises(InvalidParameterError, match="joint_vel"):
        foot_velocities(cfg, np.zeros(8), np.zeros(4))
    with pytest.raises(InvalidParameterError, match="joint_vel"):
        foot_rates(np.zeros(4))


def test_knee_range_and_spring_are_radians():
    """MJCF reads angles in degrees by default: the knee's range and spring reference must
    be the config's radians, and a standing robot's compliant knees sit near their rest
    bend (read as degrees, a 0.4 rad rest would leave them within 0.05 rad of straight)."""
    cfg = QuadrupedConfig(knee_rest=0.4, duration=1.0, static_s=1.0)
    model = mujoco.MjModel.from_xml_string(mjcf(cfg))
    sign = np.array([-1.0, -1.0, 1.0, 1.0])  # front knees bend backwards
    for n, s in zip(FEET, sign):
        j = model.joint(f"{n}_knee").id
        assert model.qpos_spring[model.jnt_qposadr[j]] == pytest.approx(s * cfg.knee_rest)
        np.testing.assert_allclose(model.jnt_range[j],
                                   sorted((s * (cfg.knee_rest + 1.0), -0.3 * s)))
    bend = simulate(cfg, np.random.default_rng(0)).frames.channels["joints"][:, 4:] * sign
    np.testing.assert_allclose(np.median(bend, axis=0), cfg.knee_rest, atol=0.1)


def test_joint_velocity_stream(run):
    js = run.frames.present["joint_vel"]
    ch = run.frames.channels
    assert np.array_equal(js, run.frames.present["joints"])
    np.testing.assert_allclose(ch["foot_vel"][js], foot_velocities(
        SHORT, ch["joints"][js], ch["joint_vel"][js]).reshape(-1, 12))
    assert np.array_equal(run.frames.present["foot_rate"], js)
    np.testing.assert_allclose(ch["foot_rate"][js],
                               foot_rates(ch["joint_vel"][js]).reshape(-1, 12))
    # its noise is the simulation's last draw (so adding the channel left every other
    # stream of a seeded run as it was), and another joint-velocity noise changes no
    # other stream
    calls = []

    class Recorder:
        def __init__(self, rng):
            self._rng = rng

        def __getattr__(self, name):
            f = getattr(self._rng, name)
            return lambda *a, **k: (calls.append((name, a)), f(*a, **k))[1]

    rec = simulate(SHORT, Recorder(np.random.default_rng(3)))
    np.testing.assert_array_equal(rec.frames.channels["joint_vel"], ch["joint_vel"])
    assert calls[-1] == ("normal", (0.0, SHORT.joint_vel_noise, (len(run.frames), 8)))
    other = simulate(QuadrupedConfig(**{**SHORT.__dict__, "joint_vel_noise": 0.0}),
                     np.random.default_rng(3))
    for k in ch:
        if k not in ("joint_vel", "foot_vel", "foot_rate"):
            np.testing.assert_array_equal(ch[k], other.frames.channels[k])
    # noise-free, the sensor agrees with central differences of the (noise-free) angles
    # (every IMU sample carries them in the simulation's output, not only the packets')
    quiet = simulate(QuadrupedConfig(**{**SHORT.__dict__, "joint_vel_noise": 0.0,
                                        "joint_noise": 0.0}), np.random.default_rng(3))
    q, dq = quiet.frames.channels["joints"], quiet.frames.channels["joint_vel"]
    gait = quiet.frames.t[1:-1] > SHORT.static_s
    central = ((q[2:] - q[:-2]) * SHORT.imu_hz / 2)[gait]
    rms = np.sqrt(np.mean((central - dq[1:-1][gait]) ** 2))
    assert rms < 0.15 * np.sqrt(np.mean(dq[1:-1][gait] ** 2))  # a sample's lag: 0.25
    resid = ch["joint_vel"][js] - other.frames.channels["joint_vel"][js]
    assert np.std(resid) == pytest.approx(SHORT.joint_vel_noise, rel=0.1)


def test_contact_point_velocity_from_the_true_state_reads_the_labels_speed(run):
    """The packets' kinematics with the true body state: the horizontal speed of the point
    touching the ground (``foot_rate`` and the sphere's radius,
    :func:`legfg.factors.stride.foot_velocity_residual`) is the simulator's slip speed to
    the kinematics' noise; the rolling sphere's centre is off by its rolling speed."""
    import gtsam

    from legfg.factors.stride import foot_velocity_residual
    from legfg.models.rigid import quat_to_rot

    fr, tr = run.frames, run.truth
    err = {0.0: [], SHORT.foot_radius: []}
    for i in np.nonzero(fr.present["foot_vel"] & (fr.t > SHORT.static_s))[0]:
        R = quat_to_rot(tr["quat"][i])
        T = gtsam.Pose3(gtsam.Rot3(R), tr["pos"][i])
        f, fv, rate = (fr.channels[k][i].reshape(4, 3) for k in ("foot_pos", "foot_vel",
                                                                 "foot_rate"))
        for j in np.nonzero(tr["contact"][i])[0]:
            for r in err:
                e, _ = foot_velocity_residual(T, tr["vel"][i], f[j], fv[j], tr["omega"][i],
                                              rate[j], r)
                err[r].append(np.hypot(*e[:2]) - tr["foot_slip"][i, j])
    rms = {r: float(np.sqrt(np.mean(np.square(e)))) for r, e in err.items()}
    assert len(err[0.0]) > 100
    assert rms[SHORT.foot_radius] < 0.6 * rms[0.0] and rms[SHORT.foot_radius] < 0.01


def test_streams_rates_and_static_start(run):
    fr, tr = run.frames, run.truth
    dt = np.diff(fr.t)
    np.testing.assert_allclose(dt, 1 / SHORT.imu_hz)
    assert fr.present["joints"].sum() == math.ceil(len(fr) / 2)  # 50 Hz of 100 Hz
    # standing still: the accelerometer reads +g up, the body does not move
    still = tr["t"] < SHORT.static_s - 0.1
    assert np.abs(tr["vel"][still]).max() < 1e-2
    acc = fr.channels["acc"][still].mean(axis=0) - tr["acc_bias"][still].mean(axis=0)
    w, x, y, z = tr["quat"][0]
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(acc, R.T @ [0, 0, 9.81], atol=0.03)
    # gait-period boundaries: one per period after the static phase
    si = tr["stride_index"]
    np.testing.assert_allclose(np.diff(tr["t"][si]), 1 / SHORT.freq, atol=1.5 / SHORT.imu_hz)
    assert tr["t"][si[0]] == pytest.approx(SHORT.static_s, abs=1e-9)
    assert [fr.kinds()[i] for i in si] == ["stride"] * si.size
    # the robot walks forward, and its feet slide on part of the contact samples
    assert tr["pos"][-1, 0] - tr["pos"][si[0], 0] > 0.05
    assert 0.05 < (tr["foot_slip"][tr["contact"]] > 0.01).mean() < 0.95


def test_noise_free_imu_integrates_to_the_true_motion():
    """Integrating a noise-free, bias-free IMU sample over its period gives the body's true
    rotation increment (the gyro is the mean of the rates the physics steps rotate with)
    and, to a few mm/s^2 (the strapdown's mid-point attitude over a sample, and
    implicitfast's damping term, which the accelerometer's explicit acceleration leaves
    out), its velocity increment.  With the gyro one physics step behind the body (as
    before the fix) the bounding body's rate errors were 5-18 mrad/s RMS, about 0.18 rad/s
    at a foot impact."""
    from legfg.models.rigid import quat_to_rot, so3_exp, so3_log

    cfg = dataclasses.replace(SHORT, gait="bound", gyro_noise=0.0, gyro_bias=0.0,
                              gyro_bias_walk=0.0, acc_noise=0.0, acc_bias=0.0,
                              acc_bias_walk=0.0)
    ds = simulate(cfg, np.random.default_rng(5))
    fr, tr = ds.frames, ds.truth
    g = np.array([0.0, 0.0, -ds.meta["g"]])
    rate_err, acc_err = [], []
    for a in range(int(cfg.static_s * cfg.imu_hz), len(fr) - 1):
        b, dt = a + 1, 1.0 / cfg.imu_hz
        R0, R1 = quat_to_rot(tr["quat"][a]), quat_to_rot(tr["quat"][b])
        w, f = fr.channels["gyro"][b], fr.channels["acc"][b]
        rate_err.append(so3_log((R0 @ so3_exp(w * dt)).T @ R1) / dt)
        Rm = R0 @ so3_exp(w * dt / 2)  # the period's mid-point attitude
        acc_err.append((tr["vel"][b] - tr["vel"][a]) / dt - (Rm @ f + g))
    rate_err, acc_err = np.array(rate_err), np.array(acc_err)
    assert np.abs(tr["omega"][-200:]).max() > 1.0  # the body does rotate fast
    assert np.sqrt(np.mean(rate_err ** 2)) < 5e-4  # rad/s (the noise model's: 5e-3)
    assert np.abs(rate_err).max() < 5e-3
    assert np.sqrt(np.mean(acc_err ** 2)) < 0.03  # m/s^2 (the noise model's: 0.05)


def test_noisy_feet_are_the_kinematics_of_the_noisy_joints(run):
    js = run.frames.present["joints"]
    q = run.frames.channels["joints"][js]
    np.testing.assert_allclose(run.frames.channels["foot_pos"][js],
                               foot_positions(SHORT, q).reshape(-1, 12))


def test_seeded_and_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("LEGFG_CACHE", str(tmp_path))
    cfg = QuadrupedConfig(duration=1.0, static_s=0.5)
    a = load(cfg, 5)
    b = load(cfg, 5)  # from the cache
    c = simulate(cfg, np.random.default_rng([5, 0]))
    for k in ("gyro", "acc", "joints"):
        np.testing.assert_array_equal(a.frames.channels[k], c.frames.channels[k])
        np.testing.assert_array_equal(a.frames.channels[k], b.frames.channels[k])
    d = load(cfg, 6)
    assert not np.array_equal(a.frames.channels["gyro"], d.frames.channels["gyro"])


def test_friction_changes_speed():
    cfg = QuadrupedConfig(duration=6.0, static_s=0.5)
    d = [simulate(QuadrupedConfig(**{**cfg.__dict__, "ground": g}), np.random.default_rng(0))
         .truth["pos"][-1, 0] for g in ("linoleum", "rubber")]
    assert d[0] > 1.1 * d[1]  # the same commands, slip makes the difference


def test_stiff_friction_cuts_the_stance_feet_creep():
    """``cone="elliptic", impratio=10`` stiffens MuJoCo's frictional constraints: on dry
    ground (friction 1.0) the loaded feet creep several times slower than under MuJoCo's
    defaults, the same commands and seed; the defaults' MJCF is MuJoCo's own."""
    base = QuadrupedConfig(gait="trot", ground=None, friction=1.0, duration=4.0,
                           static_s=0.5, drive="foot-path")
    stiff = QuadrupedConfig(**{**base.__dict__, "cone": "elliptic", "impratio": 10.0})
    assert 'cone="pyramidal" impratio="1.0"' in mjcf(base)
    assert 'cone="elliptic" impratio="10.0"' in mjcf(stiff)
    creep = []
    for cfg in (base, stiff):
        tr = simulate(cfg, np.random.default_rng(0)).truth
        late = tr["t"] > 2.0  # the gait at full amplitude
        c = tr["contact"][late].astype(bool)
        creep.append(np.median(tr["foot_slip"][late][c]))
    assert creep[1] < creep[0] / 3
    for bad in ({"cone": "conic"}, {"impratio": 0.0}, {"impratio": float("inf")}):
        with pytest.raises(InvalidParameterError):
            QuadrupedConfig(**bad)


def test_gait_and_config_checks():
    cfg = QuadrupedConfig(gait="turn", turn_ratio=0.5)
    h = hip_targets(cfg, np.array([cfg.static_s + 1.25]))[0]
    assert abs(h[1] - cfg.offset_front) == pytest.approx(0.5 * abs(h[0] - cfg.offset_front))
    assert QuadrupedConfig(ground="linoleum").friction == GROUNDS["linoleum"][0]
    for bad in ({"freq": 0.0}, {"friction": -1, "ground": None}, {"gait": "gallop"},
                {"ground": "ice"}, {"timestep": 0.003}, {"joint_hz": 30.0},
                {"duration": float("nan")}, {"foot_radius": 0.2}):
        with pytest.raises(InvalidParameterError):
            QuadrupedConfig(**bad)


def test_foot_path_drive_inverse_kinematics_and_walk():
    """``drive="foot-path"``: the servo commands are the inverse kinematics of the path
    (forward kinematics gives the path back), a stance foot moves backwards along a straight
    line at constant speed, and the simulated robot follows the path and walks forwards with
    knee servos instead of springs."""
    cfg = QuadrupedConfig(drive="foot-path", gait="trot", ground=None, friction=1.0,
                          duration=6.0, static_s=1.0)
    t = np.random.default_rng(0).uniform(0.0, 7.0, 200)
    path = foot_path(cfg, t)
    np.testing.assert_allclose(foot_positions(cfg, leg_ik(cfg, path)), path, atol=1e-12)
    np.testing.assert_array_equal(joint_targets(cfg, t), leg_ik(cfg, path))
    full = cfg.static_s + 1.0 / cfg.freq  # after the ramp
    ts = full + (np.arange(20) + 0.5) / 20 * cfg.duty / cfg.freq  # one stance of FL
    x = foot_path(cfg, ts)[:, 0, 0] - cfg.hip_x
    np.testing.assert_allclose(np.diff(x), -cfg.step_length / 20, atol=1e-12)
    np.testing.assert_allclose(foot_path(cfg, ts)[:, 0, 2], -cfg.foot_depth, atol=1e-12)
    model = mujoco.MjModel.from_xml_string(mjcf(cfg))
    assert model.nu == 8 and np.all(model.jnt_stiffness == 0)
    ds = simulate(cfg, np.random.default_rng(0))
    fr = ds.frames
    js = fr.present["joints"] & (fr.t > full)
    got = fr.channels["foot_pos"][js].reshape(-1, 4, 3)
    err = np.linalg.norm(got - foot_path(cfg, fr.t[js]), axis=-1)
    assert np.median(err) < 0.01  # the servos follow the path (the stance legs carry load)
    assert ds.truth["pos"][-1, 0] > 0.1  # it trots forwards
    with pytest.raises(InvalidParameterError) as e:
        QuadrupedConfig(drive="crawl")
    assert e.value.field == "drive"
    with pytest.raises(InvalidParameterError) as e:
        QuadrupedConfig(drive="foot-path", foot_depth=0.2)
    assert e.value.field == "foot_depth"


def test_slippery_patch_pushes_and_slip_labels():
    cfg = QuadrupedConfig(gait="trot", ground=None, friction=1.0, patches=((0.1, 0.4, 0.1),),
                          pushes=((6.0, 0, 0.5, 0.0, 0.3),), duration=14.0)
    model = mujoco.MjModel.from_xml_string(mjcf(cfg))
    frictions = sorted({round(float(model.geom_friction[g, 0]), 3)
                        for g in range(model.ngeom) if model.geom(g).name.startswith("floor")})
    assert frictions == [0.1, 1.0]  # the patch and the dry floor (config friction here)
    ds = simulate(cfg, np.random.default_rng(0))
    tr = ds.truth
    x = tr["pos"][:, 0]
    on = (x > 0.1) & (x < 0.4)
    c, s = tr["contact"], tr["slip"]
    assert on.any() and np.all(s <= c)  # a slip label only in contact
    np.testing.assert_array_equal(s, c & (tr["foot_slip"] > cfg.slip_speed))
    assert s[on][c[on]].mean() > 2 * s[~on][c[~on]].mean()  # the patch is slippery
    k = (tr["t"] > 6.0) & (tr["t"] < 6.3)
    assert s[k, 0].mean() > 0.5  # the pushed foot slides


def test_patch_and_push_checks():
    for bad in ({"patches": ((0.5, 0.2, 0.1),)}, {"patches": ((0.0, 1.0, 0.0),)},
                {"patches": ((0.0, 1.0, 0.1), (0.5, 2.0, 0.1))}, {"patches": ((0, 1),)},
                {"pushes": ((1.0, 4, 1.0, 0.0, 0.1),)}, {"pushes": ((1.0, 0, 1.0, 0.0, 0.0),)},
                {"slip_speed": 0.0}):
        with pytest.raises(InvalidParameterError):
            QuadrupedConfig(**bad)
