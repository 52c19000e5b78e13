"""Exploratory check behind slip-smoother.md, "What the mean NEES is made of": the
model-error variables' white remainder held to a zero sum over each stance half (a
bridge), as the calibration makes it at the truth.

An accumulator variable ``s`` per stance state carries the remainder: the transition is
``x_j = g(x_i, dt) + (dt / T) b + (s_j - s_i)`` (tight: the remainder's covariance times
1e-6), ``s_j - s_i ~ N(0, SCALE W dt / T)`` (``W`` the calibrated remainder), ``s = 0``
(tight) where each half starts (touchdown, the compressing half's last state) and, with
``pin``, where a half that started there ends (the extending half at liftoff).  A white
noise bridge over ``n`` steps has the mean square partial sum of white noise over the
same steps times 1/3, so ``SCALE = 3`` keeps the calibration's rule (the remainder's
mean square partial sum); ``SCALE = 1`` with ``nopin`` is the default smoother, written
this way (online rows equal to 0.001; the test that the reformulation is right).  Only the
default form (constant rate, exact event stamps, no leg-parameter variables).

    python docs/results/exploratory/bridge_remainder.py RUNS SCALE|default [nopin] [PAIRS]

Runs 0..RUNS-1 of seed 0 of slip-table1's scenarios, PAIRS (default CAM-ESMt,AAM-ESMt),
two worker processes; prints the mean NEES of the finite runs per row, over flight and
stance samples, and by sampling rate (Hz).
"""
import sys
from multiprocessing import Pool

import gtsam
import numpy as np
from nees_phases import setup  # this directory's

import legfg
import legfg.bench.slip_table1 as st
import legfg.smoothers.slip as ss
from legfg.factors.base import custom_factor
from legfg.models import slip
from legfg.smoothers.fixed_lag import FixedLagSmoother, GraphUpdate

TIGHT = 1e-6  # the transition's variance as a fraction of the remainder's


def acc_key(n):
    return gtsam.symbol("u", n)


class BridgeBuilder(ss.SlipGraphBuilder):
    scale = 3.0
    pin = True

    def reset(self, prior, restart=False):
        upd = super().reset(prior, restart)
        self.nu = -1
        self.s_key, self.s_ok, self.h_prev = None, False, None
        if self.stance:
            upd.factors.append(self._new_chain(upd, self.key, self.t, ok=False))
        return upd

    def _new_chain(self, upd, state_key_, t, ok):
        """A new accumulator at the state (s = 0, tight); returns its prior factor."""
        self.nu += 1
        k = acc_key(self.nu)
        upd.values[k] = np.zeros(4)
        upd.timestamps[k] = t
        self.s_key, self.s_ok = k, ok
        return gtsam.PriorFactorVector(k, np.zeros(4), self._tight(1.0))

    def _tight(self, dt):
        Q = self.Q * max(dt, 1e-12) / self.cfg.T
        return gtsam.noiseModel.Gaussian.Covariance(Q * TIGHT)

    def _pin(self):
        return gtsam.PriorFactorVector(self.s_key, np.zeros(4), self._tight(1.0))

    def _stance_step(self, t, mean_of, liftoff_sigma=0.0):
        # only the default form: constant rate, no leg parameters, exact events
        self.event_var = 0.0
        ki, dt = self.key, t - self.t
        x0 = mean_of(ki)
        kj = self._new_key()
        c = self.cfg
        guess, _ = self.model(x0, dt, c.k, c.c, c.rho_r, self.rho_lo)
        h = int(x0[3] >= 0)
        kb = self.bias[h]
        self.bias_mean[h] = mean_of(kb)
        me = self.model_error
        guess = guess + slip.bias_step_scale(dt, c.T, me.dt_power) * self._rate(h, x0, self.t)
        extra = []
        pend = self._pending
        if self.h_prev is not None and h != self.h_prev:  # the half switches at ki
            if self.pin and self.s_ok:
                extra.append(self._pin())
            extra.append(self._new_chain(pend, ki, self.t, ok=True))
        self.h_prev = h
        si = self.s_key
        self.nu += 1
        sj = acc_key(self.nu)
        pend.values[sj] = np.zeros(4)
        pend.timestamps[sj] = t
        self.s_key = sj
        fn = MODELS[c.motion]
        S = slip.bias_step_scale(dt, c.T, me.dt_power) * np.eye(4)
        I4 = np.eye(4)

        rl = self.rho_lo

        def residual(xs):
            pred, F = fn(xs[0], dt, c.k, c.c, c.rho_r, rl)
            return pred + S @ xs[2] + xs[4] - xs[3] - xs[1], [F, -I4, S, -I4, I4]

        f = custom_factor(self._tight(dt), [ki, kj, kb, si, sj], residual)
        w = gtsam.BetweenFactorVector(si, sj, np.zeros(4), gtsam.noiseModel.Gaussian.Covariance(
            self.scale * self.Q * dt / c.T))
        return kj, [f, w, *extra], guess, {**{b: t for b in self.bias}, si: t, sj: t}

    def add(self, frame, mean_of):
        was_stance = self.stance
        self._pending = GraphUpdate()
        upd = super().add(frame, mean_of)
        upd.values.update(self._pending.values)
        upd.timestamps.update(self._pending.timestamps)
        if was_stance and not self.stance:  # liftoff: the extending half ends
            if self.pin and self.s_ok:
                upd.factors.append(self._pin())
            self.s_key, self.h_prev = None, None
        elif not was_stance and self.stance:  # touchdown: a new chain at the stance state
            upd.factors.append(self._new_chain(upd, self.key, self.t, ok=True))
            self.h_prev = None
        return upd


MODELS = {"AAM": slip.aam_predict, "CAM": slip.cam_predict}


def smoother(ecfg, lag, me, scale, pin):
    b = BridgeBuilder(ecfg, me)
    b.scale, b.pin = scale, pin
    return FixedLagSmoother(b, lag, "incremental", relinearize_threshold=1e-2,
                            relinearize_skip=10, marginalize_every=lag / 4)


def one(args):
    motion, sensor, i, scale, pin = args
    cfg, d, Q, me, ecfg = setup(motion, sensor, i)
    if scale is None:
        sm = ss.slip_smoother(ecfg, lag=d.meta["stride_period"], model_error=me,
                              relinearize_threshold=1e-2, relinearize_skip=10)
    else:
        sm = smoother(ecfg, d.meta["stride_period"], me, scale, pin)
    try:
        res = legfg.run(sm, d, st.paper_prior(d, Q))
    except Exception as e:  # noqa
        return [dict(motion=motion, sensor=sensor, run=i, row="fail", err=str(e)[:80])]
    idx = np.nonzero(d.frames.kind_code == 0)[0]
    stance = d.truth["stance"].astype(bool)
    out = []
    for name, at in (("online", dict(zip(res.frame_index.tolist(), res.estimates))),
                     ("smoothed", sm.finish())):
        e = [at.get(int(j)) for j in idx]
        if any(g is None for g in e):
            out.append(dict(motion=motion, sensor=sensor, run=i, row=name, nees=np.inf, es=np.inf))
            continue
        X, P = np.array([g.mean for g in e]), np.array([g.cov for g in e])
        ok = np.array([g.phase == "stance" for g in e]) == stance
        err = X - d.truth["x"]
        ne = np.einsum("ni,ni->n", err, np.linalg.solve(P, err[..., None])[..., 0])
        rms = np.sqrt(np.mean(err[ok] ** 2, axis=0))
        out.append(dict(motion=motion, sensor=sensor, run=i, row=name, f=cfg.freq_hz,
                        nees=ne[ok].mean(), flight=ne[ok & ~stance].mean(),
                        stance=ne[ok & stance].mean(), rms_rho=rms[2],
                        fails=len(res.stats.get("failures", []))))
    return out


if __name__ == "__main__":
    import pandas as pd
    runs = int(sys.argv[1])
    scale = None if sys.argv[2] == "default" else float(sys.argv[2])
    pin = len(sys.argv) <= 3 or sys.argv[3] != "nopin"
    names = sys.argv[4] if len(sys.argv) > 4 else "CAM-ESMt,AAM-ESMt"
    pairs = [p.split("-") for p in names.split(",")]
    jobs = [(m, s, i, scale, pin) for m, s in pairs for i in range(runs)]
    with Pool(2) as p:
        df = pd.DataFrame(sum(p.map(one, jobs, chunksize=1), []))
    print(sys.argv[1:])
    if "err" in df:
        print(df[df.row == "fail"].to_string())
        df = df[df.row != "fail"]
    df["rate"] = pd.cut(df.f, [0, 250, 550, 1000])
    cols = ["nees", "flight", "stance", "rms_rho", "fails"]
    print(df.groupby(["motion", "sensor", "row"])[cols].mean().round(3).to_string())
    print(df.pivot_table(index=["motion", "sensor", "row"], columns="rate", values="nees",
                         observed=True).round(2).to_string())
