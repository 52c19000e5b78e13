"""Seed 003's probabilistic contact and slip detection per foot (Jenelten et al., ANYmal).

Two hidden Markov models run side by side for every foot (seed 003, Fig. 2):

- :class:`ContactHMM`, ``X_t in {N = on, F = off}``: a measurement model that is the
  product of a dynamics, a differential-kinematics and a kinematics likelihood (1), a
  transition model (2) built from the touchdown / lift-off indications (6)-(8), the forward
  recursion (3), the contact probability (4) and its threshold (5).
- :class:`SlipHMM`, ``Y_t in {S = slip, D = ground-fixed}``: the squared tangential foot
  velocity in the terrain-aligned control frame as the measurement (14)-(15), corrected by
  the contact probability (10)-(11), a transition model (12) from the stick-to-slip /
  slip-to-stick indications (16)-(18), the forward recursion (9) and the slip
  probability (13).

:class:`FootStateEstimator` runs both for ``n`` feet, validates its inputs and reports
``P(contact)`` and ``P(slip)``; a foot's reported slip probability is the HMM's (13)
times its contact probability (a foot slips only while grounded, see the class).

Inputs are plain numbers in the control frame C (z along the local terrain normal), so any
robot can supply them: the foot's normal contact force estimate (or a pressure reading in
the units of ``sigma_force``), its velocity from differential kinematics, and, where a
terrain estimate exists, its height above the terrain from kinematics.

The HMMs are discrete-time: one step per sample, as in the paper (400 Hz on ANYmal).  The
transition indications are differences between consecutive samples, so their peaks are
spread over more samples at a higher rate; the sigmas and lambdas are per-sample tuning
values and the defaults below are our choices at ANYmal's scale (the paper gives no
numbers).

Choices where the paper (or its OCR) is silent or ambiguous, each repeated where it applies:

1. The three contact likelihoods are "as proposed in [6]" and not written out in seed 003.
   We use complementary pairs bounded in [0, 1] in the style of (14)-(15): dynamics
   ``P(f | F) = exp(-f+^2 / (2 sigma_force^2))`` (off the ground the force estimate is
   zero-mean noise), ``P(f | N) = 1 - P(f | F)``; differential kinematics ``P(v | F) =
   Cexp[v_z^2]`` with ``lambda = 1 / (2 sigma_vz^2)``, ``P(v | N) = 1 - P(v | F)`` (only
   the normal velocity: a sliding contact is still a contact, footnote 2); kinematics
   ``P(h | F) = max(Phi(h / sigma_height), 1/2)``, ``P(h | N) = 1 - P(h | F)`` (saturated
   at 1/2 so an inaccurate terrain estimate can argue against a contact but never create
   one).
2. Equation (2) needs the likelihoods of the non-switching pairs, which the paper does not
   give; we take ``P(u | X_t = X_{t-1}) = 1 - P(u | X_t != X_{t-1})``.  With the paper's
   prior ``P(X_t | X_{t-1}) = 0.5`` the normalised transition probabilities are then
   exactly (7) and (8) (resp. (17) and (18) through (12)).
3. (7)-(8) and (16)-(18) are written with the velocities at ``t`` and ``t-1``; step ``t``
   uses the current and the previous sample (the first sample after a reset has no
   predecessor: no transition indication).
4. Numerical safeguards not in the paper: every single likelihood is clipped to
   ``[likelihood_floor, 1 - likelihood_floor]`` and every transition probability to
   ``[p_transition_min, 1 - p_transition_min]``, so no state becomes absorbing and the
   recursion never divides by zero.
5. The slip threshold is not given; we use 0.5 as for (5).  The initial contact
   probability is 0.5 (no prior guess), the initial slip probability 0.
6. The slip transition indication (16) differences ``Cexp[v_t^2]`` of consecutive samples
   of the foot's velocity, whatever its contact state.  A foot that touches down while
   sliding (on ice, the common case) arrives from a fast swing: its speed drops at the
   touchdown, (16) indicates slip-to-stick, and the stick-to-slip probability stays at
   its floor -- the HMM enters slip only once the measurement likelihoods have overcome
   that floor, several samples later (5 for a slide at 1.5 ``sigma_v`` in the tests; a
   whole short stance at a 50 Hz packet rate).  We weight each ``Cexp`` by its sample's
   contact probability, ``P_dY = P(X_t = N) Cexp[v_t^2] - P(X_{t-1} = N)
   Cexp[v_{t-1}^2]`` (the indication of a change of the *ground* speed; a foot off the
   ground has none), so landing on a slide indicates stick-to-slip.  With the foot in
   contact at both samples it is the paper's (16);
   ``SlipHMMConfig(contact_weighted_transitions=False)`` restores (16) as written
   (``docs/results/legged-slip.md`` measures both).  The trade-off: a foot that touches
   down still moving -- braking from its swing -- is called slipping for its first fast
   contact samples (in contact and sliding: what the simulator's labels say too, and a
   test), where (16) as written calls nothing; on a robot whose touchdown transients
   should not count as slips, (16) as written is the choice.

The public ANYmal research code (package ``probabilistic_contact_estimation``, its 2019
revision by the seed's first author) makes the same choices for the differential-kinematics
and kinematics models of item 1, for item 2 and for the likelihood floor (1e-3) of item 4;
its dynamics model compares the measured joint accelerations with the rigid-body dynamics
with and without the contact force, which needs the robot's model: the force model above is
the robot-agnostic stand-in.  (That code also low-passes the velocity of the slip
transitions and, in that revision, replaced (6)-(8) by a constant switching rate; we follow
the paper.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.validation import check_fields

__all__ = ["ContactHMM", "ContactHMMConfig", "FootStateEstimator", "SlipHMM", "SlipHMMConfig",
           "cexp", "forward_step"]

_SQRT_HALF = math.sqrt(0.5)


def cexp(x, lam):
    """``Cexp[x] = 1 - exp(-lam x)``: the CDF of the exponential PDF ``lam exp(-lam x)``
    (seed 003, before (6) and before (14)); 0 for ``x <= 0`` (a CDF).  ``x`` a number or
    an array (returns the same kind), ``lam > 0``."""
    if isinstance(lam, bool) or not isinstance(lam, (int, float, np.integer, np.floating)) \
            or not math.isfinite(lam) or lam <= 0:
        raise InvalidParameterError(f"must be a finite number > 0, got {lam!r}", field="lam")
    if np.ndim(x) == 0:
        return -math.expm1(-lam * max(float(x), 0.0))
    return -np.expm1(-lam * np.maximum(np.asarray(x, dtype=float), 0.0))


def _cexp(x: float, lam: float) -> float:
    """:func:`cexp` for a number ``x >= 0`` without checks (the per-sample hot path)."""
    return -math.expm1(-lam * x)


def _clip(p: float, lo: float) -> float:
    return lo if p < lo else (1.0 - lo if p > 1.0 - lo else p)


def forward_step(alpha: tuple[float, float], p_01: float, p_10: float, l0: float,
                 l1: float) -> tuple[float, float]:
    """One step of a two-state HMM's forward recursion, normalised: ``alpha`` the previous
    posterior of states (0, 1), ``p_01`` / ``p_10`` the probabilities of switching from 0
    to 1 / from 1 to 0, ``l0`` / ``l1`` the measurement likelihoods.  Seed 003's (3)-(4)
    (contact, 0 = N) and (9), (13) (slip, 0 = S)."""
    a0, a1 = alpha
    b0 = l0 * (a0 * (1.0 - p_01) + a1 * p_10)
    b1 = l1 * (a0 * p_01 + a1 * (1.0 - p_10))
    s = b0 + b1
    if not s > 0.0:  # unreachable with positive floors; keep the prediction, not a NaN
        b0, b1 = a0 * (1.0 - p_01) + a1 * p_10, a0 * p_01 + a1 * (1.0 - p_10)
        s = b0 + b1
    return b0 / s, b1 / s


def _probability_checks(names, open_upper=0.5):
    return [(n, (lambda v: 0.0 < v < open_upper), f"must be in (0, {open_upper})")
            for n in names]


@dataclass(frozen=True)
class ContactHMMConfig:
    """The contact HMM's tuning (SI units; the paper gives no values, the defaults are ours
    at ANYmal's scale, ~30 kg at 400 Hz).

    - ``sigma_force`` (N, or the unit of the caller's pressure reading): spread of the
      normal contact force estimate while the foot is off the ground (dynamics model of (1),
      ``lambda_force = 1 / (2 sigma_force^2)``).
    - ``sigma_vz`` (m/s): spread of the foot's normal velocity while grounded (differential
      kinematics model of (1), ``lambda_vz = 1 / (2 sigma_vz^2)``).
    - ``sigma_height`` (m): uncertainty of the foot height above the terrain estimate
      (kinematics model of (1)).
    - ``lambda_transition`` (s^2/m^2): the lambda of ``Cexp`` in the transition indications
      (6)-(8) (the paper's tuning parameter; 50 is ``sigma = 0.1 m/s``).
    - ``threshold``: contact iff ``P(X_t = N) > threshold`` (5): 0.5.
    - ``p_contact0``: ``P(X_0 = N)`` after a reset (0.5: no prior guess).
    - ``likelihood_floor``, ``p_transition_min``: numerical safeguards (not in the paper):
      each likelihood is clipped to ``[floor, 1 - floor]``, each transition probability to
      ``[p_min, 1 - p_min]``.
    """

    sigma_force: float = 20.0
    sigma_vz: float = 0.05
    sigma_height: float = 0.02
    lambda_transition: float = 50.0
    threshold: float = 0.5
    p_contact0: float = 0.5
    likelihood_floor: float = 1e-3
    p_transition_min: float = 1e-4

    def __post_init__(self) -> None:
        check_fields(self, [(f, (lambda v: v > 0), "must be > 0") for f in (
            "sigma_force", "sigma_vz", "sigma_height", "lambda_transition")]
            + [("threshold", (lambda v: 0.0 < v < 1.0), "must be in (0, 1)"),
               ("p_contact0", (lambda v: 0.0 <= v <= 1.0), "must be in [0, 1]")]
            + _probability_checks(("likelihood_floor", "p_transition_min")))

    @property
    def lambda_force(self) -> float:
        return 1.0 / (2.0 * self.sigma_force ** 2)

    @property
    def lambda_vz(self) -> float:
        return 1.0 / (2.0 * self.sigma_vz ** 2)


@dataclass(frozen=True)
class SlipHMMConfig:
    """The slip HMM's tuning (SI units).

    - ``sigma_v`` (m/s): the per-axis standard deviation of the tangential foot velocity of a
      ground-fixed foot; ``lam = 1 / (2 sigma_v^2)`` is the gain of (14)-(16).  Under pure
      noise of exactly ``sigma_v``, ``Cexp[v^2]`` is uniform on [0, 1] (it is the CDF of
      ``v^2``), so set it above the velocity estimate's actual noise (our default 0.1 m/s).
    - ``threshold``: slipping iff ``P(Y_t = S) > threshold`` (the paper thresholds (13)
      without a value; 0.5).
    - ``p_slip0``: ``P(Y_0 = S)`` after a reset (0).
    - ``contact_weighted_transitions``: weight each ``Cexp`` of the transition indication
      (16) by its sample's contact probability (module docstring, item 6; default True).
      False is the paper's (16) as written.
    - ``likelihood_floor``, ``p_transition_min``: numerical safeguards as in
      :class:`ContactHMMConfig` (not in the paper).
    """

    sigma_v: float = 0.1
    threshold: float = 0.5
    p_slip0: float = 0.0
    contact_weighted_transitions: bool = True
    likelihood_floor: float = 1e-3
    p_transition_min: float = 1e-4

    def __post_init__(self) -> None:
        check_fields(self, [("sigma_v", (lambda v: v > 0), "must be > 0"),
                            ("threshold", (lambda v: 0.0 < v < 1.0), "must be in (0, 1)"),
                            ("p_slip0", (lambda v: 0.0 <= v <= 1.0), "must be in [0, 1]")]
                     + _probability_checks(("likelihood_floor", "p_transition_min")))
        if not isinstance(self.contact_weighted_transitions, (bool, np.bool_)):
            raise InvalidParameterError(f"must be a bool, got "
                                        f"{self.contact_weighted_transitions!r}",
                                        field="contact_weighted_transitions")

    @property
    def lam(self) -> float:
        """The gain ``lambda = 1 / (2 sigma_v^2)`` of (14)-(16)."""
        return 1.0 / (2.0 * self.sigma_v ** 2)


def _number(name: str, v) -> float:
    """A finite float, else :class:`InvalidDataError` naming ``name``."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise InvalidDataError(f"not a number: {v!r}", field=name) from None
    if not math.isfinite(x):
        raise InvalidDataError(f"non-finite value {x!r}", field=name)
    return x


def _probability(name: str, v) -> float:
    x = _number(name, v)
    if not 0.0 <= x <= 1.0:
        raise InvalidDataError(f"a probability must be in [0, 1], got {x!r}", field=name)
    return x


class ContactHMM:
    """One foot's contact HMM (seed 003, Section II-A), ``X_t in {N, F}``.

    Per sample, :meth:`update` takes the foot's normal contact force estimate ``force``
    (dynamics), its normal velocity ``v_z`` in the control frame (differential kinematics;
    positive away from the terrain) and optionally its height ``height`` above the terrain
    (kinematics; None where no terrain estimate exists: the model is left out of (1)), and
    returns ``P(X_t = N | history)`` (4)."""

    def __init__(self, config: ContactHMMConfig | None = None):
        config = ContactHMMConfig() if config is None else config
        if not isinstance(config, ContactHMMConfig):
            raise InvalidParameterError(f"expected a ContactHMMConfig, got {config!r}",
                                        field="contact_cfg")
        self.config = config
        self.reset()

    def reset(self, p_contact: float | None = None) -> None:
        """Back to ``P(X_0 = N) = p_contact`` (default: the config's ``p_contact0``), with no
        previous sample."""
        p = self.config.p_contact0 if p_contact is None else _probability("p_contact",
                                                                         p_contact)
        self.alpha = (float(p), 1.0 - float(p))  # normalised (N, F), (4)
        self.vz_prev: float | None = None
        self.likelihoods = (1.0, 1.0)  # the last sample's (P(u | N), P(u | F)), (1)
        self.transition = (0.0, 0.0)  # the last (P(N | F), P(F | N)), (7)-(8) after (2)

    @property
    def p_contact(self) -> float:
        return self.alpha[0]

    @property
    def in_contact(self) -> bool:
        """The contact state (5)."""
        return self.alpha[0] > self.config.threshold

    def measurement_likelihoods(self, force: float, v_z: float,
                                height: float | None = None) -> tuple[float, float]:
        """``(P(u | N), P(u | F))``: the measurement model (1), the product of

        - dynamics: ``P(f | F) = exp(-lambda_force f+^2)`` with ``f+ = max(force, 0)`` (a
          pulling force is no evidence of contact), ``P(f | N) = 1 - P(f | F)``;
        - differential kinematics: ``P(v | F) = Cexp[v_z^2]`` with ``lambda_vz``,
          ``P(v | N) = 1 - P(v | F)`` (the normal velocity only: a sliding foot keeps its
          contact, seed 003's footnote 2);
        - kinematics: ``P(h | F) = max(Phi(height / sigma_height), 1/2)``, ``P(h | N) = 1 -
          P(h | F)`` (saturated: it can only argue for "off"); omitted if ``height`` is None.

        The paper takes these models from [6] without writing them out; the forms above are
        our choice (module docstring, item 1).  Each factor is clipped to ``[floor, 1 -
        floor]``."""
        c = self.config
        lo = c.likelihood_floor
        fp = force if force > 0.0 else 0.0
        p_f_off = _clip(math.exp(-c.lambda_force * fp * fp), lo)
        p_v_off = _clip(_cexp(v_z * v_z, c.lambda_vz), lo)
        l_on, l_off = (1.0 - p_f_off) * (1.0 - p_v_off), p_f_off * p_v_off
        if height is not None:
            phi = 0.5 * math.erfc(-height / c.sigma_height * _SQRT_HALF)
            p_h_off = _clip(phi if phi > 0.5 else 0.5, lo)
            l_on, l_off = l_on * (1.0 - p_h_off), l_off * p_h_off
        return l_on, l_off

    def transition_probabilities(self, v_z: float, v_z_prev: float) -> tuple[float, float]:
        """``(P(X_t = N | X_{t-1} = F), P(X_t = F | X_{t-1} = N))`` from (6)-(8): with
        ``v_up = max(v_z, 0)``, ``v_dn = min(v_z, 0)``,

        - touchdown (7): ``-min{Cexp[v_dn,t^2] - Cexp[v_dn,t-1^2], 0}`` (the downward
          velocity vanishing),
        - lift-off (8): ``max{Cexp[v_up,t^2] - Cexp[v_up,t-1^2], 0}`` (an upward velocity
          appearing);

        the two peaks of (6) at the swing's height extremum cancel by construction.  Through
        (2) with the complementary non-switching likelihoods and the prior 0.5 (module
        docstring, item 2) these are the transition probabilities themselves; clipped to
        ``[p_transition_min, 1 - p_transition_min]``."""
        c = self.config
        lam = c.lambda_transition
        up, up_prev = max(v_z, 0.0), max(v_z_prev, 0.0)
        dn, dn_prev = min(v_z, 0.0), min(v_z_prev, 0.0)
        p_td = -min(_cexp(dn * dn, lam) - _cexp(dn_prev * dn_prev, lam), 0.0)
        p_lo = max(_cexp(up * up, lam) - _cexp(up_prev * up_prev, lam), 0.0)
        pm = c.p_transition_min
        return _clip(p_td, pm), _clip(p_lo, pm)

    def transition_matrix(self, v_z: float, v_z_prev: float) -> np.ndarray:
        """(2) as a row-stochastic matrix ``A[i, j] = P(X_t = j | X_{t-1} = i)``, states
        ``(N, F)``."""
        p_td, p_lo = self.transition_probabilities(v_z, v_z_prev)
        return np.array([[1.0 - p_lo, p_lo], [p_td, 1.0 - p_td]])

    def update(self, force: float, v_z: float, height: float | None = None) -> float:
        """One sample: the forward recursion (3) and ``P(X_t = N)`` (4).  Non-finite inputs
        raise :class:`~legfg.errors.InvalidDataError` before the state changes."""
        force, v_z = _number("force", force), _number("v_z", v_z)
        height = None if height is None else _number("height", height)
        return self._step(force, v_z, height)

    def _step(self, force: float, v_z: float, height: float | None) -> float:
        prev = v_z if self.vz_prev is None else self.vz_prev
        p_td, p_lo = self.transition_probabilities(v_z, prev)
        l_on, l_off = self.measurement_likelihoods(force, v_z, height)
        self.alpha = forward_step(self.alpha, p_lo, p_td, l_on, l_off)
        self.vz_prev = v_z
        self.likelihoods, self.transition = (l_on, l_off), (p_td, p_lo)
        return self.alpha[0]


class SlipHMM:
    """One foot's slip HMM (seed 003, Section II-B), ``Y_t in {S, D}``.

    Per sample, :meth:`update` takes the squared tangential foot velocity ``v_t2 = v_x^2 +
    v_y^2`` in the terrain-aligned control frame and the foot's current contact probability
    ``P(X_t = N)`` (4), and returns ``P(Y_t = S | history)`` (13)."""

    def __init__(self, config: SlipHMMConfig | None = None):
        config = SlipHMMConfig() if config is None else config
        if not isinstance(config, SlipHMMConfig):
            raise InvalidParameterError(f"expected a SlipHMMConfig, got {config!r}",
                                        field="slip_cfg")
        self.config = config
        self.reset()

    def reset(self, p_slip: float | None = None) -> None:
        p = self.config.p_slip0 if p_slip is None else _probability("p_slip", p_slip)
        self.beta = (float(p), 1.0 - float(p))  # normalised (S, D), (13)
        self.v2_prev: float | None = None
        self.pc_prev = 1.0
        self.likelihoods = (1.0, 1.0)  # the last (P(u | S, X), P(u | D, X)), (10)-(11)
        self.transition = (0.0, 0.0)  # the last (P(S | D), P(D | S)), (17)-(18) after (12)

    @property
    def p_slip(self) -> float:
        return self.beta[0]

    @property
    def slipping(self) -> bool:
        return self.beta[0] > self.config.threshold

    def measurement_likelihoods(self, v_t2: float, p_contact: float) -> tuple[float, float]:
        """``(P(u | S, X_t), P(u | D, X_t))``: (14) ``P(u | S) = Cexp[v_t2]``, (15) ``P(u |
        D) = 1 - Cexp[v_t2]`` with ``lambda = 1 / (2 sigma_v^2)`` (``Cexp`` clipped to
        ``[floor, 1 - floor]``), corrected by the contact probability ``p = P(X_t = N)``:
        (10) ``P(u | S) p`` and (11) ``P(u | D) p + (1 - p)``."""
        c = _clip(_cexp(v_t2, self.config.lam), self.config.likelihood_floor)
        return c * p_contact, (1.0 - c) * p_contact + (1.0 - p_contact)

    def transition_probabilities(self, v_t2: float, v_t2_prev: float, p_contact: float = 1.0,
                                 p_contact_prev: float = 1.0) -> tuple[float, float]:
        """``(P(Y_t = S | Y_{t-1} = D), P(Y_t = D | Y_{t-1} = S))`` from (16)
        ``P_dY = Cexp[v_t2,t] - Cexp[v_t2,t-1]``: stick-to-slip (17) ``max{P_dY, 0}``,
        slip-to-stick (18) ``-min{P_dY, 0}``; through (12) with the complementary
        non-switching likelihoods (module docstring, item 2) these are the transition
        probabilities; clipped to ``[p_transition_min, 1 - p_transition_min]``.  With
        ``contact_weighted_transitions`` each ``Cexp`` is weighted by its sample's
        contact probability (module docstring, item 6); at ``p_contact = p_contact_prev
        = 1`` (the defaults) this is the paper's (16)."""
        lam = self.config.lam
        c, c_prev = _cexp(v_t2, lam), _cexp(v_t2_prev, lam)
        if self.config.contact_weighted_transitions:
            c, c_prev = c * p_contact, c_prev * p_contact_prev
        d = c - c_prev
        pm = self.config.p_transition_min
        return _clip(max(d, 0.0), pm), _clip(-min(d, 0.0), pm)

    def transition_matrix(self, v_t2: float, v_t2_prev: float, p_contact: float = 1.0,
                          p_contact_prev: float = 1.0) -> np.ndarray:
        """(12) as ``A[i, j] = P(Y_t = j | Y_{t-1} = i)``, states ``(S, D)``."""
        p_ds, p_sd = self.transition_probabilities(v_t2, v_t2_prev, p_contact,
                                                   p_contact_prev)
        return np.array([[1.0 - p_sd, p_sd], [p_ds, 1.0 - p_ds]])

    def update(self, v_t2: float, p_contact: float) -> float:
        """One sample: the forward recursion (9) and ``P(Y_t = S)`` (13).  A negative or
        non-finite ``v_t2`` or a ``p_contact`` outside [0, 1] raises
        :class:`~legfg.errors.InvalidDataError` before the state changes."""
        v_t2 = _number("v_t2", v_t2)
        if v_t2 < 0.0:
            raise InvalidDataError(f"a squared speed must be >= 0, got {v_t2!r}",
                                   field="v_t2")
        return self._step(v_t2, _probability("p_contact", p_contact))

    def _step(self, v_t2: float, p_contact: float) -> float:
        prev, pc_prev = ((v_t2, p_contact) if self.v2_prev is None
                         else (self.v2_prev, self.pc_prev))
        p_ds, p_sd = self.transition_probabilities(v_t2, prev, p_contact, pc_prev)
        l_s, l_d = self.measurement_likelihoods(v_t2, p_contact)
        self.beta = forward_step(self.beta, p_sd, p_ds, l_s, l_d)
        self.v2_prev, self.pc_prev = v_t2, p_contact
        self.likelihoods, self.transition = (l_s, l_d), (p_ds, p_sd)
        return self.beta[0]


def _per_foot(cfg, cls, n: int, name: str) -> list:
    if cfg is None or isinstance(cfg, cls):
        return [cfg] * n
    if isinstance(cfg, Sequence) and not isinstance(cfg, str) and len(cfg) == n \
            and all(isinstance(c, cls) for c in cfg):
        return list(cfg)
    raise InvalidParameterError(f"expected a {cls.__name__} or a sequence of {n}", field=name)


class FootStateEstimator:
    """Contact and slip probabilities of ``n_feet`` feet (seed 003, Fig. 2).

    ``contact_cfg`` / ``slip_cfg``: one config for every foot or a sequence of ``n_feet``
    (default configs if None).  Each :meth:`update` runs, for every foot given, the contact
    HMM on its force, normal velocity and height, then the slip HMM on its squared
    tangential velocity with the new contact probability ((10)-(11) use ``P(X_t = N)``).

    Reported slip probability: ``P(slip) = P(Y_t = S) P(X_t = N)``, the slip HMM's (13)
    scaled by the contact probability, so a foot never reports a slip more likely than its
    contact.  (10)-(11) already pull (13) towards "ground-fixed" while a foot is off the
    ground, but not at once: with (16) as written (``contact_weighted_transitions=False``)
    a foot lifting off while sliding keeps a high (13) for a few samples (the weighted
    indication sees the ground speed vanish and (13) follows the contact).  Where the
    scaling turns a slip decision off (``P(Y_t = S) > threshold >= P(slip)``) the event
    is counted in ``stats["slip_off_ground_corrected"]``; the
    uncorrected (13) is in :attr:`p_slip_raw`.  The HMMs' own recursions are unchanged.

    ``stats`` also counts ``updates`` (calls), ``foot_updates``, and the thresholded
    decisions' changes ``touchdowns``, ``liftoffs``, ``slip_onsets``, ``slip_ends`` (from
    each foot's second sample on); ``t`` is the sum of the ``dt`` given.
    """

    def __init__(self, n_feet: int, contact_cfg=None, slip_cfg=None):
        if isinstance(n_feet, bool) or not isinstance(n_feet, (int, np.integer)) \
                or n_feet < 1:
            raise InvalidParameterError(f"must be an integer >= 1, got {n_feet!r}",
                                        field="n_feet")
        self.n_feet = int(n_feet)
        self.contact = [ContactHMM(c) for c in _per_foot(contact_cfg, ContactHMMConfig,
                                                          self.n_feet, "contact_cfg")]
        self.slip = [SlipHMM(c) for c in _per_foot(slip_cfg, SlipHMMConfig, self.n_feet,
                                                   "slip_cfg")]
        self._thr_contact = np.array([h.config.threshold for h in self.contact])
        self._thr_slip = np.array([h.config.threshold for h in self.slip])
        self.reset()

    def reset(self) -> None:
        for h in self.contact:
            h.reset()
        for h in self.slip:
            h.reset()
        n = self.n_feet
        self.p_contact = np.array([h.p_contact for h in self.contact])
        self.p_slip_raw = np.array([h.p_slip for h in self.slip])
        self.p_slip = self.p_slip_raw * self.p_contact
        self._seen = np.zeros(n, dtype=bool)
        self.t = 0.0
        self.stats = {"updates": 0, "foot_updates": 0, "slip_off_ground_corrected": 0,
                      "touchdowns": 0, "liftoffs": 0, "slip_onsets": 0, "slip_ends": 0}

    @property
    def in_contact(self) -> np.ndarray:
        """Contact states (5), (n,) bool."""
        return self.p_contact > self._thr_contact

    @property
    def slipping(self) -> np.ndarray:
        """Slip states from the reported (corrected) slip probabilities, (n,) bool."""
        return self.p_slip > self._thr_slip

    # -- input validation (nothing changes before all of it passed) ----------------------
    def _feet(self, feet) -> np.ndarray:
        if feet is None:
            return np.arange(self.n_feet)
        a = np.asarray(feet)
        if a.ndim == 0:
            a = a.reshape(1)
        if a.ndim != 1 or a.size == 0 or a.dtype.kind not in "iu":
            raise InvalidDataError(f"feet must be a non-empty 1-D sequence of integers, got "
                                   f"{feet!r}", field="feet")
        bad = a[(a < 0) | (a >= self.n_feet)]
        if bad.size:
            raise InvalidDataError(f"foot index {int(bad[0])} out of range [0, "
                                   f"{self.n_feet})", field="feet")
        if np.unique(a).size != a.size:
            raise InvalidDataError("a foot is given twice", field="feet")
        return a

    @staticmethod
    def _array(name: str, v, shape: tuple[int, ...]) -> np.ndarray:
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            raise InvalidDataError("values are not numbers", field=name) from None
        if a.shape != shape:
            raise InvalidDataError(f"shape {a.shape}, expected {shape}", field=name)
        if not np.isfinite(a).all():
            i = int(np.nonzero(~np.isfinite(a).reshape(shape[0], -1).all(axis=1))[0][0])
            raise InvalidDataError(f"non-finite value for input row {i}", field=name)
        return a

    def update(self, dt: float, force, velocity, height=None, feet=None
               ) -> tuple[np.ndarray, np.ndarray]:
        """One sample of the feet ``feet`` (all if None; indices in ``[0, n_feet)``, each
        once).

        ``force`` (k,): normal contact force estimates (N, or the unit of ``sigma_force``);
        ``velocity`` (k, 3): foot velocities in the control frame (x, y tangential, z along
        the terrain normal; m/s); ``height`` (k,) or None: foot heights above the terrain
        (m).  Returns copies of ``(p_contact, p_slip)``, (n_feet,) each (feet not given keep
        their last values).  ``dt`` (s, > 0) is checked and summed into :attr:`t`; the HMMs
        are discrete-time (one step per sample, see the module docstring).  A bad ``dt``,
        foot index, shape or non-finite value raises
        :class:`~legfg.errors.InvalidDataError` naming the field, before any state changes.
        """
        try:
            dt_f = float(dt)
        except (TypeError, ValueError):
            raise InvalidDataError(f"not a number: {dt!r}", field="dt") from None
        if not (math.isfinite(dt_f) and dt_f > 0.0):
            raise InvalidDataError(f"must be finite and > 0, got {dt_f!r}", field="dt")
        idx = self._feet(feet)
        k = idx.size
        f = self._array("force", force, (k,))
        v = self._array("velocity", velocity, (k, 3))
        h = None if height is None else self._array("height", height, (k,))

        st = self.stats
        on_before, slip_before = self.in_contact, self.slipping
        for j in range(k):
            i = int(idx[j])
            ch, sh = self.contact[i], self.slip[i]
            was_on, was_slip = bool(on_before[i]), bool(slip_before[i])
            vx, vy, vz = float(v[j, 0]), float(v[j, 1]), float(v[j, 2])
            pc = ch._step(float(f[j]), vz, None if h is None else float(h[j]))
            ps = sh._step(vx * vx + vy * vy, pc)
            reported = ps * pc
            thr = sh.config.threshold
            if ps > thr >= reported:
                st["slip_off_ground_corrected"] += 1
            self.p_contact[i], self.p_slip_raw[i], self.p_slip[i] = pc, ps, reported
            if self._seen[i]:
                on, slipping = pc > ch.config.threshold, reported > thr
                st["touchdowns"] += int(on and not was_on)
                st["liftoffs"] += int(was_on and not on)
                st["slip_onsets"] += int(slipping and not was_slip)
                st["slip_ends"] += int(was_slip and not slipping)
            self._seen[i] = True
        st["updates"] += 1
        st["foot_updates"] += k
        self.t += dt_f
        return self.p_contact.copy(), self.p_slip.copy()
