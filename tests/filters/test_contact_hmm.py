"""legfg.filters.contact_hmm: seed 003's contact and slip HMMs per foot on synthetic gaits
(stance, swing, stick-slip), their forward recursion against an independent computation,
and the estimator's input validation."""

import dataclasses
import itertools
import math

import numpy as np
import pytest

from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.filters.contact_hmm import (
    ContactHMM,
    ContactHMMConfig,
    FootStateEstimator,
    SlipHMM,
    SlipHMMConfig,
    cexp,
)

DT = 1.0 / 400.0  # the paper's rate
F_STANCE = 150.0  # N, a loaded ANYmal leg


# -- synthetic feet -----------------------------------------------------------------------
def gait(n_cycles=3, stance=80, swing=120, height=0.08, v_swing=1.0, rng=None):
    """One foot's walking inputs: stance (loaded, still) then a half-sine swing
    ``h = H sin(pi s / T)`` (lift-off and touchdown at a non-trivial velocity, as the paper
    assumes) moving forward at ``v_swing``.  Returns force, velocity (L, 3), height and the
    truth (True in contact)."""
    f, v, h, on = [], [], [], []
    T = swing * DT
    for _ in range(n_cycles):
        for _ in range(stance):
            f.append(F_STANCE), v.append([0.0, 0.0, 0.0]), h.append(0.0), on.append(True)
        for k in range(swing):
            s = (k + 0.5) * DT
            f.append(0.0)
            v.append([v_swing, 0.0, height * math.pi / T * math.cos(math.pi * s / T)])
            h.append(height * math.sin(math.pi * s / T))
            on.append(False)
    f, v, h = np.array(f), np.array(v), np.array(h)
    if rng is not None:
        f = f + rng.normal(0.0, 5.0, f.shape)
        v = v + rng.normal(0.0, 0.01, v.shape)
        h = h + rng.normal(0.0, 0.002, h.shape)
    return f, v, h, np.array(on)


def run(est, f, v, h):
    """Feed one foot's sequence; returns p_contact, p_slip, p_slip_raw per step."""
    out = []
    for k in range(len(f)):
        pc, ps = est.update(DT, [f[k]], [v[k]], [h[k]])
        out.append((pc[0], ps[0], est.p_slip_raw[0]))
    return np.array(out).T


def first_true(mask):
    idx = np.nonzero(mask)[0]
    return int(idx[0]) if idx.size else None


# -- Cexp and configs ---------------------------------------------------------------------
def test_cexp_limits():
    assert cexp(0.0, 3.0) == 0.0
    assert cexp(-2.0, 3.0) == 0.0  # a CDF: nothing below zero
    assert cexp(1e6, 3.0) == 1.0
    assert cexp(1.0 / 3.0, 3.0) == pytest.approx(1.0 - math.exp(-1.0), rel=1e-15)
    assert cexp(1e-12, 2.0) == pytest.approx(2e-12, rel=1e-9)  # precise near 0 (expm1)
    x = np.linspace(0.0, 5.0, 101)
    y = cexp(x, 1.5)
    assert isinstance(y, np.ndarray) and np.all(np.diff(y) > 0)
    assert np.all((y >= 0) & (y < 1))
    np.testing.assert_allclose(y, [cexp(float(xi), 1.5) for xi in x], rtol=0, atol=1e-15)
    # lambda = 1 / (2 sigma^2): for (v_x, v_y) ~ N(0, sigma^2) each, Cexp[v^2] is the CDF of
    # v^2, so Cexp of the samples is uniform (what makes (14)-(15) a calibrated test)
    rng = np.random.default_rng(0)
    sigma = 0.1
    v2 = (rng.normal(0, sigma, (20000, 2)) ** 2).sum(axis=1)
    u = cexp(v2, SlipHMMConfig(sigma_v=sigma).lam)
    assert abs(np.mean(u) - 0.5) < 0.01 and abs(np.mean(u < 0.25) - 0.25) < 0.01
    for bad in (0.0, -1.0, math.inf, math.nan, True):
        with pytest.raises(InvalidParameterError):
            cexp(1.0, bad)


@pytest.mark.parametrize("cls, field, value", [
    (ContactHMMConfig, "sigma_force", 0.0), (ContactHMMConfig, "sigma_vz", -0.1),
    (ContactHMMConfig, "sigma_height", math.nan), (ContactHMMConfig, "lambda_transition", 0),
    (ContactHMMConfig, "threshold", 1.0), (ContactHMMConfig, "p_contact0", 1.5),
    (ContactHMMConfig, "likelihood_floor", 0.0), (ContactHMMConfig, "p_transition_min", 0.5),
    (ContactHMMConfig, "sigma_force", "20"), (SlipHMMConfig, "sigma_v", 0.0),
    (SlipHMMConfig, "threshold", 0.0), (SlipHMMConfig, "p_slip0", -0.1),
    (SlipHMMConfig, "likelihood_floor", 0.7), (SlipHMMConfig, "p_transition_min", math.inf),
])
def test_configs_reject_impossible_values(cls, field, value):
    with pytest.raises(InvalidParameterError) as e:
        cls(**{field: value})
    assert e.value.field == field


def test_config_lambdas():
    c = ContactHMMConfig(sigma_force=10.0, sigma_vz=0.2)
    assert c.lambda_force == pytest.approx(1 / 200) and c.lambda_vz == pytest.approx(12.5)
    assert SlipHMMConfig(sigma_v=0.05).lam == pytest.approx(200.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.sigma_vz = 1.0


# -- the models' properties ---------------------------------------------------------------
def test_transition_indications_touchdown_liftoff_and_no_apex_peaks():
    """(7)-(8): lift-off (upward velocity appearing) raises P(N->F) only, touchdown (downward
    velocity vanishing) raises P(F->N) only, the swing's height extremum (v_z through 0)
    raises neither."""
    hmm = ContactHMM()
    pm = hmm.config.p_transition_min
    p_td, p_lo = hmm.transition_probabilities(0.3, 0.0)  # lift-off
    assert p_lo == pytest.approx(cexp(0.09, 50.0)) and p_td == pm
    p_td, p_lo = hmm.transition_probabilities(0.0, -0.3)  # touchdown
    assert p_td == pytest.approx(cexp(0.09, 50.0)) and p_lo == pm
    for a, b in [(0.2, 0.1), (0.1, -0.1), (-0.1, -0.2), (0.0, -0.3), (0.3, 0.05)]:
        # (previous, current) at the apex and mid-swing: the upward velocity decreasing or
        # the downward velocity growing
        assert hmm.transition_probabilities(b, a) == (pm, pm)
    A = hmm.transition_matrix(0.3, 0.0)
    np.testing.assert_allclose(A.sum(axis=1), 1.0)
    s = SlipHMM()
    p_ds, p_sd = s.transition_probabilities(0.01, 0.0)  # stick-to-slip (17)
    assert p_ds == pytest.approx(cexp(0.01, s.config.lam)) and p_sd == s.config.p_transition_min
    p_ds, p_sd = s.transition_probabilities(0.0, 0.01)  # slip-to-stick (18)
    assert p_sd == pytest.approx(cexp(0.01, s.config.lam)) and p_ds == s.config.p_transition_min
    # a jump far above sigma_v: a near-certain switch, clipped to 1 - p_transition_min
    assert s.transition_probabilities(0.25, 0.0)[0] == 1 - s.config.p_transition_min


def test_slip_likelihoods_are_corrected_by_contact():
    """(10)-(11): off the ground the slip measurement cannot argue for a slip."""
    s = SlipHMM()
    ls, ld = s.measurement_likelihoods(1.0, 0.0)
    assert ls == 0.0 and ld == 1.0
    ls, ld = s.measurement_likelihoods(1.0, 1.0)
    assert ls == pytest.approx(1 - s.config.likelihood_floor) and ls + ld == pytest.approx(1)
    c = cexp(0.01, s.config.lam)
    ls, ld = s.measurement_likelihoods(0.01, 0.3)
    assert ls == pytest.approx(0.3 * c) and ld == pytest.approx(0.3 * (1 - c) + 0.7)


def test_standing_foot_stays_in_contact_without_slip():
    """Four loaded, still feet with sensor noise: in contact from the first samples on,
    P(slip) ~ 0, no decision ever changes."""
    rng = np.random.default_rng(1)
    est = FootStateEstimator(4)
    L = 800
    pcs, pss = [], []
    for _ in range(L):
        f = F_STANCE + rng.normal(0, 10.0, 4)
        v = rng.normal(0, 0.01, (4, 3))
        h = rng.normal(0, 0.002, 4)
        pc, ps = est.update(DT, f, v, h)
        pcs.append(pc), pss.append(ps)
    pcs, pss = np.array(pcs), np.array(pss)
    assert pcs[2:].min() > 0.999
    assert pss.max() < 0.01 and pss.mean() < 1e-3
    assert est.in_contact.all() and not est.slipping.any()
    s = est.stats
    assert s["liftoffs"] == s["touchdowns"] == s["slip_onsets"] == 0
    assert s["updates"] == L and s["foot_updates"] == 4 * L
    assert est.t == pytest.approx(L * DT)


@pytest.mark.parametrize("noisy", [False, True])
def test_swing_foot_leaves_and_regains_contact_within_a_few_steps(noisy):
    """Walking: lift-off detected within 3 samples, the whole swing (apex included) off
    contact, touchdown detected within 3 samples; the swing foot's forward motion
    (1 m/s, far above sigma_v) is never reported as a slip."""
    rng = np.random.default_rng(2) if noisy else None
    stance, swing, n = 80, 120, 3
    f, v, h, on = gait(n, stance, swing, rng=rng)
    pc, ps, raw = run(FootStateEstimator(1), f, v, h)
    est_on = pc > 0.5
    for c in range(n):
        lo = c * (stance + swing) + stance  # first swing sample
        td = lo + swing  # first stance sample of the next cycle
        assert first_true(~est_on[lo:]) <= 2, f"cycle {c}: lift-off late"
        assert not est_on[lo + 3:td].any(), f"cycle {c}: contact during swing"
        if td < len(f):
            assert first_true(est_on[td:]) <= 2, f"cycle {c}: touchdown late"
            assert est_on[td + 3:td + stance].all()
    assert np.mean(est_on == on) > 0.97
    assert np.all(ps <= pc) and ps.max() < 0.5


def test_counts_one_touchdown_and_liftoff_per_cycle():
    f, v, h, _ = gait(4)
    est = FootStateEstimator(1)
    run(est, f, v, h)
    assert est.stats["liftoffs"] == 4 and est.stats["touchdowns"] == 3
    assert est.stats["slip_onsets"] == 0


@pytest.mark.parametrize("onset", ["jump", "ramp"])
@pytest.mark.parametrize("angle", [0.0, 2.0])
def test_stance_slip_flagged_with_bounded_latency_and_unflagged_after(onset, angle):
    """A loaded foot starts to slide at 0.5 m/s (5 sigma_v) in direction ``angle``: the
    slip is flagged after the onset and within 2 samples of the speed passing 2 sigma_v
    (jump or a 20-sample ramp), stays flagged while sliding, and is unflagged within 2
    samples of the speed falling below sigma_v; the sliding foot stays in contact."""
    rng = np.random.default_rng(3)
    L, t0, t1, n_ramp = 400, 100, 250, 20
    speed = np.zeros(L)
    if onset == "jump":
        speed[t0:t1] = 0.5
    else:
        speed[t0:t1] = np.minimum(np.arange(1, t1 - t0 + 1) / n_ramp, 1.0) * 0.5
        speed[t1:t1 + n_ramp] = 0.5 * (1 - np.arange(1, n_ramp + 1) / n_ramp)
    v = np.zeros((L, 3))
    v[:, 0], v[:, 1] = speed * math.cos(angle), speed * math.sin(angle)
    v += rng.normal(0, 0.01, v.shape)
    f = F_STANCE + rng.normal(0, 5.0, L)
    h = np.zeros(L)
    est = FootStateEstimator(1)
    pc, ps, _ = run(est, f, v, h)
    sigma = est.slip[0].config.sigma_v
    fast = np.linalg.norm(v[:, :2], axis=1) > 2 * sigma
    k_fast = first_true(fast)
    k_flag = first_true(ps > 0.5)
    assert k_fast is not None and t0 <= k_flag <= k_fast + 2
    still_fast = fast & (np.arange(L) < t1)
    assert ps[still_fast & (np.arange(L) >= k_fast + 2)].min() > 0.9
    slow_again = first_true((np.linalg.norm(v[:, :2], axis=1) < sigma)
                            & (np.arange(L) >= t1))
    k_unflag = first_true((ps < 0.5) & (np.arange(L) > k_flag))
    assert slow_again is not None and k_unflag <= slow_again + 2
    assert ps[slow_again + 3:].max() < 0.01
    assert pc[1:].min() > 0.99  # a sliding foot is a grounded foot (footnote 2)
    assert est.stats["slip_onsets"] == 1 and est.stats["slip_ends"] == 1


def test_a_foot_landing_on_a_slide():
    """A foot swings forward at 1 m/s and touches down still sliding at 0.15 m/s (1.5
    sigma_v) for 60 samples, then sticks.  With the contact-weighted transitions (choice
    6) the slide is flagged at the touchdown sample; with (16) as written the drop from
    the swing speed indicates slip-to-stick and the flag waits for the likelihoods to
    overcome the transition floor (here 5 samples, 100 ms at a 50 Hz packet rate).  Both
    unflag once the foot sticks, and in contact at both samples the two forms agree."""
    delay = {}
    for weighted in (True, False):
        rng = np.random.default_rng(6)
        f, v, h, on = gait(n_cycles=2, rng=rng)
        td = [k for k in range(1, on.size) if on[k] and not on[k - 1]][0]
        v[td:td + 60, 0] = 0.15 + rng.normal(0.0, 0.01, 60)  # the slide after the touchdown
        est = FootStateEstimator(1, slip_cfg=SlipHMMConfig(
            contact_weighted_transitions=weighted))
        pc, ps, _ = run(est, f, v, h)
        assert pc[td:td + 60].min() > 0.5
        delay[weighted] = first_true((ps > 0.5) & (np.arange(on.size) >= td)) - td
        assert ps[delay[weighted] + td + 2:td + 60].min() > 0.75  # flagged throughout
        assert ps[td + 65:td + 80].max() < 0.01
    assert delay[True] <= 1 and delay[False] >= delay[True] + 3
    a, b = SlipHMM(SlipHMMConfig()), SlipHMM(SlipHMMConfig(contact_weighted_transitions=False))
    assert a.transition_probabilities(0.04, 0.01) == b.transition_probabilities(0.04, 0.01)
    assert a.transition_probabilities(0.04, 0.01, 0.5, 0.0)[0] == pytest.approx(
        cexp(0.04, a.config.lam) * 0.5)
    with pytest.raises(InvalidParameterError, match="bool"):
        SlipHMMConfig(contact_weighted_transitions=1)


def test_a_braking_touchdown_is_a_slip_only_while_fast():
    """The trade-off of choice 6: a foot touches down still moving at 0.3 m/s (3 sigma_v)
    and brakes to 0.1, 0.03, 0 m/s over three samples while its force ramps up.  The
    weighted indication calls the first, fast contact sample a slip (in contact and
    sliding, as the simulator's labels would) and lets go as the foot slows: below 0.05
    two samples later; (16) as written calls none of it."""
    out = {}
    for weighted in (True, False):
        f, v, h, on = gait(n_cycles=2)
        td = [k for k in range(1, on.size) if on[k] and not on[k - 1]][0]
        f[td:td + 3] = F_STANCE * np.array([0.1, 0.3, 0.7])
        v[td:td + 4, 0], v[td:td + 4, 2] = [0.3, 0.1, 0.03, 0.0], 0.0
        est = FootStateEstimator(1, slip_cfg=SlipHMMConfig(
            contact_weighted_transitions=weighted))
        pc, ps, _ = run(est, f, v, h)
        assert pc[td] > 0.5
        out[weighted] = ps[td:td + 80]
    assert out[True][0] > 0.9 and out[True][2:].max() < 0.05
    assert out[False].max() < 0.05


def test_off_ground_foot_never_reports_slip_above_contact_probability():
    """Random feet (forces switching on and off, velocities up to 2 m/s, heights up to
    0.1 m): the reported P(slip) never exceeds P(contact); a foot lifting off while
    sliding has the correction flip its slip decision, counted in the stats."""
    rng = np.random.default_rng(4)
    est = FootStateEstimator(4)
    on = np.ones(4, bool)
    for _ in range(3000):
        on ^= rng.random(4) < 0.03
        f = np.where(on, rng.uniform(20, 200, 4), rng.uniform(0, 10, 4))
        v = rng.normal(0, 0.7, (4, 3))
        h = np.where(on, 0.0, rng.uniform(0, 0.1, 4))
        pc, ps = est.update(DT, f, v, h)
        assert np.all(ps <= pc)
        assert np.all(ps <= est.p_slip_raw)

    # lift-off while sliding: force fading over 5 samples, the foot rising and still sliding
    f = np.r_[np.full(100, F_STANCE), np.maximum(F_STANCE - 30.0 * np.arange(1, 101), 0)]
    v = np.zeros((200, 3))
    v[50:, 0] = 0.5
    v[100:, 2] = np.minimum(np.arange(1, 101) * DT * 12.5, 0.5)
    h = np.r_[np.zeros(100), np.cumsum(v[100:, 2]) * DT]
    for weighted in (False, True):
        est = FootStateEstimator(1, slip_cfg=SlipHMMConfig(
            contact_weighted_transitions=weighted))
        pc, ps, raw = run(est, f, v, h)
        assert ps[60:100].min() > 0.9  # sliding on the ground
        assert np.all(ps <= pc) and ps[110:].max() < 1e-6
        corrected = (raw > 0.5) & (ps <= 0.5)
        assert est.stats["slip_off_ground_corrected"] == corrected.sum()
        # (16) as written keeps (13) high after the lift-off and the correction acts; the
        # weighted indication sees the ground speed vanish and (13) follows the contact
        assert corrected.any() != weighted


# -- the forward recursion against an independent computation -----------------------------
def _ref_contact_terms(cfg, f, v, h):
    """(1) and (6)-(8) recomputed with numpy (the models as the module documents them)."""
    lo, pm = cfg.likelihood_floor, cfg.p_transition_min
    vz = v[:, 2]
    p_f_off = np.clip(np.exp(-np.maximum(f, 0) ** 2 / (2 * cfg.sigma_force ** 2)), lo, 1 - lo)
    p_v_off = np.clip(1 - np.exp(-vz ** 2 / (2 * cfg.sigma_vz ** 2)), lo, 1 - lo)
    phi = np.array([0.5 * (1 + math.erf(x / (cfg.sigma_height * math.sqrt(2)))) for x in h])
    p_h_off = np.clip(np.maximum(phi, 0.5), lo, 1 - lo)
    L = np.stack([(1 - p_f_off) * (1 - p_v_off) * (1 - p_h_off), p_f_off * p_v_off * p_h_off],
                 axis=1)
    lam = cfg.lambda_transition

    def C(x):
        return 1 - np.exp(-lam * x ** 2)

    prev = np.r_[vz[:1], vz[:-1]]
    up, up_p, dn, dn_p = (np.maximum(vz, 0), np.maximum(prev, 0), np.minimum(vz, 0),
                          np.minimum(prev, 0))
    p_td = np.clip(-np.minimum(C(dn) - C(dn_p), 0), pm, 1 - pm)
    p_lo = np.clip(np.maximum(C(up) - C(up_p), 0), pm, 1 - pm)
    A = np.array([[[1 - a, a], [b, 1 - b]] for a, b in zip(p_lo, p_td)])  # (N, F) rows
    return L, A


def _ref_slip_terms(cfg, v, pc):
    lo, pm, lam = cfg.likelihood_floor, cfg.p_transition_min, 1 / (2 * cfg.sigma_v ** 2)
    v2 = v[:, 0] ** 2 + v[:, 1] ** 2
    c = np.clip(1 - np.exp(-lam * v2), lo, 1 - lo)
    L = np.stack([c * pc, (1 - c) * pc + 1 - pc], axis=1)
    C = (1 - np.exp(-lam * v2)) * (pc if cfg.contact_weighted_transitions else 1.0)
    d = C - np.r_[C[:1], C[:-1]]
    p_ds, p_sd = np.clip(np.maximum(d, 0), pm, 1 - pm), np.clip(-np.minimum(d, 0), pm, 1 - pm)
    A = np.array([[[1 - a, a], [b, 1 - b]] for a, b in zip(p_sd, p_ds)])  # (S, D) rows
    return L, A


def _by_enumeration(prior, L, A):
    """P(state_t = 0 | 1:t) for every t, summing the joint over all 2^(t+1) state paths."""
    T = len(L)
    out = []
    for t in range(T):
        tot = np.zeros(2)
        for path in itertools.product((0, 1), repeat=t + 2):  # x_{-1} (prior), x_0..x_t
            p = prior[path[0]]
            for s in range(t + 1):
                p *= A[s, path[s], path[s + 1]] * L[s, path[s + 1]]
            tot[path[-1]] += p
        out.append(tot[0] / tot.sum())
    return np.array(out)


def _by_matrices(prior, L, A):
    """The scaled forward algorithm in matrix form: alpha_t = L_t * (A_t^T alpha_{t-1})."""
    a = np.asarray(prior, float)
    out = []
    for t in range(len(L)):
        a = L[t] * (A[t].T @ a)
        a = a / a.sum()
        out.append(a[0])
    return np.array(out)


def _random_inputs(rng, T):
    on = (np.arange(T) // 7) % 2 == 0
    f = np.where(on, rng.uniform(10, 60, T), rng.uniform(-5, 15, T))
    v = rng.normal(0, 0.15, (T, 3))
    h = np.where(on, rng.normal(0, 0.01, T), rng.uniform(0, 0.05, T))
    return f, v, h


@pytest.mark.parametrize("weighted", [True, False])
@pytest.mark.parametrize("T, method", [(7, _by_enumeration), (200, _by_matrices)])
def test_forward_recursion_matches_direct_computation(T, method, weighted):
    """Both HMMs' posteriors equal the 2-state forward algorithm computed independently
    (numpy, from the documented models): by summing over every state path on a short
    sequence, in matrix form on a long one."""
    rng = np.random.default_rng(5)
    f, v, h = _random_inputs(rng, T)
    ccfg = ContactHMMConfig(sigma_force=20.0, p_contact0=0.3)
    scfg = SlipHMMConfig(p_slip0=0.2, contact_weighted_transitions=weighted)
    est = FootStateEstimator(1, ccfg, scfg)
    pc, _, raw = run(est, f, v, h)
    L, A = _ref_contact_terms(ccfg, f, v, h)
    np.testing.assert_allclose(pc, method([0.3, 0.7], L, A), rtol=1e-9, atol=1e-12)
    Ls, As = _ref_slip_terms(scfg, v, pc)
    np.testing.assert_allclose(raw, method([0.2, 0.8], Ls, As), rtol=1e-9, atol=1e-12)
    # the single-foot classes run the same recursion
    c, s = ContactHMM(ccfg), SlipHMM(scfg)
    for k in range(T):
        assert c.update(f[k], v[k, 2], h[k]) == pc[k]
        assert s.update(v[k, 0] ** 2 + v[k, 1] ** 2, pc[k]) == raw[k]


def test_height_is_optional():
    """Without a terrain estimate the kinematics model drops out of (1)."""
    rng = np.random.default_rng(6)
    f, v, h = _random_inputs(rng, 50)
    est = FootStateEstimator(1)
    pcs = [est.update(DT, [f[k]], [v[k]])[0][0] for k in range(50)]
    cfg = ContactHMMConfig()
    L, A = _ref_contact_terms(cfg, f, v, np.zeros(50))  # h = 0: P(h | F) = P(h | N) = 1/2
    np.testing.assert_allclose(pcs, _by_matrices([0.5, 0.5], L, A), rtol=1e-9)


# -- validation, determinism --------------------------------------------------------------
GOOD = dict(dt=DT, force=np.full(4, F_STANCE), velocity=np.zeros((4, 3)), height=np.zeros(4))


@pytest.mark.parametrize("change, field", [
    ({"feet": [4]}, "feet"), ({"feet": [-1]}, "feet"), ({"feet": [1, 1]}, "feet"),
    ({"feet": [0.5]}, "feet"), ({"feet": []}, "feet"),
    ({"force": [150.0, np.nan, 150.0, 150.0]}, "force"),
    ({"force": np.full(3, 150.0)}, "force"), ({"force": ["a"] * 4}, "force"),
    ({"velocity": np.zeros((4, 2))}, "velocity"),
    ({"velocity": np.r_[np.zeros((3, 3)), [[0, np.inf, 0]]]}, "velocity"),
    ({"height": [0.0, 0.0, -np.inf, 0.0]}, "height"), ({"height": np.zeros((4, 1))}, "height"),
    ({"dt": 0.0}, "dt"), ({"dt": -DT}, "dt"), ({"dt": np.nan}, "dt"), ({"dt": "x"}, "dt"),
    ({"feet": [0, 2]}, "force"),  # two feet, four forces
])
def test_bad_input_raises_typed_error_before_changing_state(change, field):
    rng = np.random.default_rng(7)
    est, twin = FootStateEstimator(4), FootStateEstimator(4)
    for _ in range(10):
        args = dict(dt=DT, force=rng.uniform(0, 200, 4), velocity=rng.normal(0, 0.3, (4, 3)),
                    height=rng.uniform(0, 0.05, 4))
        est.update(**args), twin.update(**args)
    before = (est.p_contact.copy(), est.p_slip.copy(), dict(est.stats), est.t,
              [c.alpha for c in est.contact], [s.beta for s in est.slip])
    with pytest.raises(InvalidDataError) as e:
        est.update(**{**GOOD, **change})
    assert e.value.field == field
    after = (est.p_contact, est.p_slip, est.stats, est.t, [c.alpha for c in est.contact],
             [s.beta for s in est.slip])
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])
    assert before[2:] == after[2:]
    np.testing.assert_array_equal(est.update(**GOOD)[1], twin.update(**GOOD)[1])


def test_single_foot_classes_validate():
    with pytest.raises(InvalidDataError) as e:
        ContactHMM().update(np.nan, 0.0)
    assert e.value.field == "force"
    with pytest.raises(InvalidDataError) as e:
        ContactHMM().update(1.0, 0.0, height=math.inf)
    assert e.value.field == "height"
    with pytest.raises(InvalidDataError) as e:
        SlipHMM().update(-1.0, 0.5)
    assert e.value.field == "v_t2"
    with pytest.raises(InvalidDataError) as e:
        SlipHMM().update(0.1, 1.5)
    assert e.value.field == "p_contact"
    with pytest.raises(InvalidDataError):
        ContactHMM().reset(p_contact=2.0)


@pytest.mark.parametrize("kwargs, field", [
    ({"n_feet": 0}, "n_feet"), ({"n_feet": 2.0}, "n_feet"), ({"n_feet": True}, "n_feet"),
    ({"n_feet": 4, "contact_cfg": SlipHMMConfig()}, "contact_cfg"),
    ({"n_feet": 4, "slip_cfg": [SlipHMMConfig()] * 3}, "slip_cfg"),
])
def test_estimator_rejects_bad_parameters(kwargs, field):
    with pytest.raises(InvalidParameterError) as e:
        FootStateEstimator(**kwargs)
    assert e.value.field == field


def test_subset_of_feet_and_per_foot_configs():
    cfgs = [ContactHMMConfig(sigma_force=s) for s in (10.0, 20.0, 30.0)]
    est = FootStateEstimator(3, cfgs)
    assert [c.config.sigma_force for c in est.contact] == [10.0, 20.0, 30.0]
    pc0, ps0 = est.update(DT, np.full(3, F_STANCE), np.zeros((3, 3)))
    pc1, ps1 = est.update(DT, [0.0], [[0.0, 0.0, 0.5]], [0.05], feet=[2])
    np.testing.assert_array_equal(pc1[:2], pc0[:2])
    assert pc1[2] < pc0[2]
    pc2, _ = est.update(DT, [0.0], [[0.0, 0.0, 0.5]], feet=1)  # one foot as a scalar index
    assert pc2[1] < pc1[1] and pc2[2] == pc1[2]
    assert est.stats["foot_updates"] == 5


def test_deterministic_and_reset_restarts():
    rng = np.random.default_rng(8)
    seq = [(rng.uniform(0, 200, 4), rng.normal(0, 0.5, (4, 3)), rng.uniform(0, 0.05, 4))
           for _ in range(300)]
    a, b = FootStateEstimator(4), FootStateEstimator(4)
    ra = [a.update(DT, *s) for s in seq]
    rb = [b.update(DT, *s) for s in seq]
    for (pa, sa), (pb, sb) in zip(ra, rb):
        np.testing.assert_array_equal(pa, pb), np.testing.assert_array_equal(sa, sb)
    stats = dict(a.stats)
    a.reset()
    assert a.stats["updates"] == 0 and a.t == 0.0
    np.testing.assert_array_equal(a.p_contact, 0.5)
    ra2 = [a.update(DT, *s) for s in seq]
    for (pa, sa), (pb, sb) in zip(ra, ra2):
        np.testing.assert_array_equal(pa, pb), np.testing.assert_array_equal(sa, sb)
    assert a.stats == stats
