"""Interacting multiple model (IMM) estimation per plane, batched over aircraft (thesis §3.3).

The aircraft hybrid model (thesis §3.3.5, docs/thesis.md §3) has two independent planes:

* horizontal, state [ξ, ξ̇, ξ̈, η, η̇, η̈] (m, m/s, m/s²), modes CV / CT;
* vertical, state [z, ż] (m, m/s), modes CH / CD.

Each mode is a linear model x(k+1) = A(dt) x(k) + B(dt) w(k), Cov(B w) = Q(dt) (:class:`MotionModel`);
the modes follow a Markov chain Π in the library convention ``Π[i, j] = p(m(k+1) = j | m(k) = i)``
(eq. 3.18, :class:`ModeChain`). One IMM cycle (Bar-Shalom; eqs. 3.19–3.25):

1. mixing probabilities μ_ij = π_ij μ_i / c_j, c_j = Σ_i π_ij μ_i            (3.19)
2. mixed initial estimates x̂_0j, P_0j with the spread-of-means term          (3.20–3.21)
3. every mode-matched filter predicts and updates from (x̂_0j, P_0j)          (kalman.py)
4. mode likelihoods Λ_j from the pre-update residual                         (3.22)
5. μ_j ∝ Λ_j c_j, in log space (log-sum-exp)                                 (3.23)
6. combined estimate and covariance with the spread term                     (3.24–3.25)

Mode probabilities are carried as log μ (B, r), so no likelihood ever underflows.

The cycle exists twice, by design, and nowhere else:

* :func:`imm_cycle_bl` — **the fast step**, batch-last (aircraft axis last, :mod:`hier_intent.inference.kalman`),
  composed of :func:`imm_mix_bl`, a mode-matched filter kernel, :func:`imm_mode_update_bl` and
  :func:`imm_combine_bl`. The estimator (:mod:`hier_intent.inference.estimation`) calls it through
  :func:`imm_cycle_correlated_bl` / :func:`imm_cycle_quantized_bl`, which only choose the filter;
  the leading-batch functions (:func:`imm_step_correlated`, :func:`imm_step_standard`,
  :func:`imm_step_quantized`, :func:`imm_mix`, …) are layout adapters of the same code.
* :func:`imm_step_reference` — **the reference step**: one aircraft, the equations above written
  out with plain loops; the oracle the fast step is tested against (tests/test_imm.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from hier_intent.model import check_transition_matrix

from .kalman import (
    contract_bl,
    correlated_step_bl,
    predict_bl,
    selection_index,
    quantized_update_bl,
    standard_update_bl,
)

__all__ = [
    "MotionModel",
    "ModeChain",
    "PlaneModel",
    "IMMResult",
    "imm_mix",
    "imm_mode_update",
    "imm_combine",
    "imm_step_correlated",
    "imm_step_standard",
    "imm_step_quantized",
    "imm_step_reference",
    "imm_mix_bl",
    "imm_mode_update_bl",
    "imm_combine_bl",
    "imm_cycle_bl",
    "imm_cycle_correlated_bl",
    "imm_cycle_standard_bl",
    "imm_cycle_quantized_bl",
    "horizontal_plane",
    "vertical_plane",
    "H_POS",
    "H_VEL",
    "H_ACC",
    "C_POS_VEL",
    "C_POS",
    "C_ALT",
    "DEFAULT_Q_CV",
    "DEFAULT_Q_CT",
    "DEFAULT_Q_CH",
    "DEFAULT_Q_CD",
    "DEFAULT_PI_H",
    "DEFAULT_PI_V",
]

#: Indices of position, velocity and acceleration (east, north) in the horizontal state.
H_POS = (0, 3)
H_VEL = (1, 4)
H_ACC = (2, 5)
#: Horizontal ADS-B measurement matrix, y = [ξ, ξ̇, η, η̇] (thesis §3.3.5, C_h).
C_POS_VEL = np.zeros((4, 6))
C_POS_VEL[[0, 1, 2, 3], [0, 1, 3, 4]] = 1.0
#: Position-only measurement matrix, y = [ξ, η] (sources without velocity, e.g. TrajAir).
C_POS = np.zeros((2, 6))
C_POS[[0, 1], [0, 3]] = 1.0
#: Vertical measurement row, y = z (C_v).
C_ALT = np.array([1.0, 0.0])

# --- Design values of the hybrid model (docs/thesis.md §3; tuned in docs/estimation.md "Tuning") --------------
# The figures quoted are 200-run Monte Carlo results at 50 kt with the thesis's ADS-B errors
# (hier_intent.learning.experiments.mode_detection; regenerate with
# hier_intent.learning.experiments.mode_detection.tuning_report()).
#: CV: white acceleration per axis, (m/s²)². Thesis value 0.5² kept.
DEFAULT_Q_CV = 0.5**2
#: CT: Wiener-sequence acceleration increment per axis and report, (m/s²)² (a design choice). 1.0² puts the 50%
#: turn-detection point at ≈ 1.85 °/s (P_detect: 1 °/s 0.00, 1.5 °/s 0.00, 1.75 °/s 0.17, 2 °/s 0.99,
#: 3 °/s 1.00; false detections 0.00 at every rate); 0.8² moves it to ≈ 1.55 °/s (too sensitive),
#: 1.1² to ≈ 1.95 °/s with larger start-time errors (3 °/s: 1.9 s vs 1.8 s).
DEFAULT_Q_CT = 1.0**2
#: CH: white vertical velocity driving the altitude random walk, (m/s)² [reconstructed, tuned]. With
#: q_CD below: P_detect 100 ft/min 0.005, 150 ft/min 0.34, 200 ft/min 0.995, ≥ 300 ft/min 1.00, false
#: detections 0.00. The thesis's 1.0 makes CH absorb climbs (200 ft/min: 0.14).
DEFAULT_Q_CH = 0.3**2
#: CD: white vertical acceleration, (m/s²)² (reconstructed from the thesis text): the thesis's 1.0 kept (0.7² detects
#: 150 ft/min climbs 79% of the time, against the design goal "CH below 200 ft/min").
DEFAULT_Q_CD = 1.0**2
#: Π_h, the IMM's horizontal mode chain (reconstructed from the thesis text). The OCR of the thesis's eq. (§3.3.5) reads
#: "0.9 / Π_h = / 0.1 , Π_v = 0.95 0.05 / 0.05 0.95 / 0.1 0.9", i.e. Π_h = [[.9, .1], [.1, .9]]
#: (docs/thesis.md read [[.95, .05], [.05, .95]]). 0.1 switching shortens the IMM's lag: turn start-time
#: error at 3 °/s 1.8 s (2.3 s with 0.05), at 2.5 °/s 2.45 s (3.3 s). This is the IMM's design chain;
#: hier_intent.model.ModeTransitionModel (the simulated pilots' chain) is not changed.
DEFAULT_PI_H = np.array([[0.9, 0.1], [0.1, 0.9]])
#: Π_v (reconstructed from the thesis text): [[.9, .1], [.1, .9]] (docs/thesis.md). The other OCR reading, 0.05 switching, delays
#: climb detection (start-time error at 200 ft/min 5.7 s vs 4.2 s) without lowering false changes.
DEFAULT_PI_V = np.array([[0.9, 0.1], [0.1, 0.9]])


def _dt_array(dt):
    return np.asarray(dt, dtype=float)


@dataclass(frozen=True)
class MotionModel:
    """One mode's linear dynamics with discrete white process noise.

    Kinds (per horizontal axis the state is [p, v, a]; vertically [z, ż]):

    ``"cv"``  nearly constant velocity, white acceleration: A = [[1, dt, 0], [0, 1, 0], [0, 0, 0]],
              B = [dt²/2, dt, 0]ᵀ (acceleration reset to 0: A is singular; the filters need no A⁻¹).
    ``"cv_hold"``  the same but A[2, 2] = 1 (the acceleration is carried, unused): an invertible CV
              for checks against the thesis's A⁻¹ form.
    ``"ct"``  Wiener-sequence acceleration: A = [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]],
              B = [dt²/2, dt, 1]ᵀ.
    ``"ch"``  nearly constant altitude: A = [[1, 0], [0, 0]], B = [dt, 0]ᵀ (altitude random walk
              driven by a white vertical velocity; ż reset to 0).
    ``"cd"``  nearly constant vertical speed, white vertical acceleration: A = [[1, dt], [0, 1]],
              B = [dt²/2, dt]ᵀ.

    Q(dt) = q B(dt) B(dt)ᵀ: the thesis's discrete model at dt = T, and the usual discrete white-noise
    form at other dt (as filterpy's ``Q_discrete_white_noise``). Horizontal kinds act on both axes
    with the 6-state layout [ξ, ξ̇, ξ̈, η, η̇, η̈].

    Attributes
    ----------
    kind : str
    q : float
        Variance of w per step (units above).
    """

    kind: str
    q: float

    def __post_init__(self):
        if self.kind not in ("cv", "cv_hold", "ct", "ch", "cd"):
            raise ValueError(f"unknown motion model kind {self.kind!r}")
        if not (np.isfinite(self.q) and self.q >= 0):
            raise ValueError(f"process noise q must be finite and ≥ 0, got {self.q}")

    @property
    def n(self) -> int:
        """State dimension (6 horizontal, 2 vertical)."""
        return 2 if self.kind in ("ch", "cd") else 6

    def matrices(self, dt):
        """A(dt), Q(dt) with shape dt.shape + (n, n)."""
        A, Qf = self.matrices_factor(dt)
        return A, Qf @ np.swapaxes(Qf, -1, -2)

    def matrices_factor(self, dt):
        """A(dt) (dt.shape + (n, n)) and a factor Q_f = B(dt) √q of Q = Q_f Q_fᵀ (dt.shape + (n, l)),
        l = 2 (one noise input per horizontal axis) or 1 (vertical)."""
        dt = _dt_array(dt)
        z = np.zeros_like(dt)
        o = np.ones_like(dt)
        if self.kind in ("ch", "cd"):
            if self.kind == "ch":
                A = np.stack([np.stack([o, z], -1), np.stack([z, z], -1)], -2)
                Bv = np.stack([dt, z], -1)
            else:
                A = np.stack([np.stack([o, dt], -1), np.stack([z, o], -1)], -2)
                Bv = np.stack([0.5 * dt * dt, dt], -1)
            return A, np.sqrt(self.q) * Bv[..., :, None]
        h = 0.5 * dt * dt
        if self.kind == "ct":
            A3 = np.stack([np.stack([o, dt, h], -1), np.stack([z, o, dt], -1), np.stack([z, z, o], -1)], -2)
            B3 = np.stack([h, dt, o], -1)
        else:
            last = o if self.kind == "cv_hold" else z
            A3 = np.stack([np.stack([o, dt, z], -1), np.stack([z, o, z], -1), np.stack([z, z, last], -1)], -2)
            B3 = np.stack([h, dt, z], -1)
        A = np.zeros(dt.shape + (6, 6))
        A[..., :3, :3] = A3
        A[..., 3:, 3:] = A3
        Qf = np.zeros(dt.shape + (6, 2))
        Qf[..., :3, 0] = np.sqrt(self.q) * B3
        Qf[..., 3:, 1] = np.sqrt(self.q) * B3
        return A, Qf


@dataclass(frozen=True)
class ModeChain:
    """A mode Markov chain per report period T, ``Π[i, j] = p(m(k+1) = j | m(k) = i)`` (eq. 3.18).

    For a report interval dt ≠ T the chain is applied dt/T times: Π(dt) = Π^(dt/T) (closed form for
    two modes: eigenvalues 1 and λ = 1 − π_01 − π_10; fractional powers need λ > 0).

    Attributes
    ----------
    P : ndarray (r, r)
    period_s : float
        T (1 s).
    """

    P: np.ndarray
    period_s: float = 1.0
    _eig: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        P = check_transition_matrix(self.P, "mode transition matrix")
        if np.any(P.sum(axis=0) <= 0):
            raise ValueError("mode transition matrix has an unreachable mode (a zero column)")
        object.__setattr__(self, "P", P)
        w, V = np.linalg.eig(P)
        ok = bool(np.all(np.abs(w.imag) < 1e-12) and np.all(w.real > 0))
        eig = (w.real, V.real, np.linalg.inv(V).real) if ok else None
        object.__setattr__(self, "_eig", eig)

    @property
    def r(self) -> int:
        return self.P.shape[0]

    def stationary(self) -> np.ndarray:
        """Stationary distribution π Π = π."""
        w, V = np.linalg.eig(self.P.T)
        v = np.abs(V[:, np.argmin(np.abs(w - 1.0))].real)
        return v / v.sum()

    def power_bl(self, dt):
        """Π(dt) for the batch-last cores: (r, r) for a scalar dt, (r, r, B) for dt of shape (B,)."""
        out = self.power(dt)
        return out if np.ndim(dt) == 0 else np.ascontiguousarray(np.moveaxis(out, 0, -1))

    def power(self, dt):
        """Π(dt) = Π^(dt/T); shape (r, r) when dt is a scalar, dt.shape + (r, r) otherwise."""
        s = _dt_array(dt) / self.period_s
        if s.ndim == 0 and s == 1.0:
            return self.P
        if self._eig is None:
            if np.all(s == np.round(s)):
                out = np.stack([np.linalg.matrix_power(self.P, int(k)) for k in s.ravel()])
                return out.reshape(s.shape + self.P.shape)
            raise ValueError("Π^(dt/T) for non-integer dt/T needs a chain with real positive eigenvalues")
        w, V, Vi = self._eig
        return (V * (w ** s[..., None])[..., None, :]) @ Vi


@dataclass(frozen=True)
class PlaneModel:
    """The IMM's hybrid model for one plane: the mode-matched motion models and their Markov chain."""

    models: tuple
    chain: ModeChain
    names: tuple = ()

    def __post_init__(self):
        ns = {m.n for m in self.models}
        if len(ns) != 1:
            raise ValueError("all models of a plane must share the state dimension")
        if len(self.models) != self.chain.r:
            raise ValueError("number of motion models does not match the mode chain")

    @property
    def n(self) -> int:
        return self.models[0].n

    @property
    def r(self) -> int:
        return len(self.models)

    def transition(self, dt):
        """Stacked A, Q of all modes: shape dt.shape + (r, n, n)."""
        A, Q, _ = self.transition_factor(dt)
        return A, Q

    def _poly(self):
        """Coefficients of A(dt) = A0 + dt A1 + dt²/2 A2 and Q_f(dt) likewise (every entry is a
        polynomial of degree ≤ 2 in dt), from exact evaluations at dt = 0, 1, 2."""
        cached = self.__dict__.get("_poly_cache")
        if cached is None:
            (A0, F0), (A1_, F1_), (A2_, F2_) = (self.transition_factor(float(d))[::2] for d in (0, 1, 2))
            c2A, c2F = A2_ - 2 * A1_ + A0, F2_ - 2 * F1_ + F0
            cached = (A0, A1_ - A0 - 0.5 * c2A, c2A, F0, F1_ - F0 - 0.5 * c2F, c2F)
            self.__dict__["_poly_cache"] = cached
        return cached

    def transition_bl(self, dt):
        """A, Q for the batch-last cores: (r, n, n) for a scalar dt, (r, n, n, B) for dt of shape (B,)."""
        if np.ndim(dt) == 0:
            return self.transition(dt)
        dt = np.asarray(dt, float)
        A0, A1, A2, F0, F1, F2 = self._poly()
        h = 0.5 * dt * dt
        A = A0[..., None] + A1[..., None] * dt + A2[..., None] * h
        F = F0[..., None] + F1[..., None] * dt + F2[..., None] * h  # Q_f (r, n, l, B)
        return A, contract_bl("rilb,rjlb->rijb", F, F)

    def transition_factor(self, dt):
        """Stacked A (… r, n, n), Q (…, r, n, n) and Q factors (…, r, n, l) of all modes."""
        mats = [m.matrices_factor(dt) for m in self.models]
        A = np.stack([a for a, _ in mats], axis=-3)
        Qf = np.stack([f for _, f in mats], axis=-3)
        return A, Qf @ np.swapaxes(Qf, -1, -2), Qf


def horizontal_plane(q_cv: float = DEFAULT_Q_CV, q_ct: float = DEFAULT_Q_CT, P=None,
                     cv_kind: str = "cv") -> PlaneModel:
    """The horizontal CV/CT hybrid model (thesis §3.3.5) with Π_h (default :data:`DEFAULT_PI_H`).

    ``cv_kind="cv_hold"`` gives CV an invertible A (acceleration carried) for checks against the
    thesis's A⁻¹ form of the correlated-noise filter.
    """
    P = DEFAULT_PI_H if P is None else P
    return PlaneModel((MotionModel(cv_kind, q_cv), MotionModel("ct", q_ct)), ModeChain(P), ("CV", "CT"))


def vertical_plane(q_ch: float = DEFAULT_Q_CH, q_cd: float = DEFAULT_Q_CD, P=None) -> PlaneModel:
    """The vertical CH/CD hybrid model (thesis §3.3.5) with Π_v (default :data:`DEFAULT_PI_V`)."""
    P = DEFAULT_PI_V if P is None else P
    return PlaneModel((MotionModel("ch", q_ch), MotionModel("cd", q_cd)), ModeChain(P), ("CH", "CD"))


class IMMResult(NamedTuple):
    """Output of one IMM cycle.

    Leading-batch functions (:func:`imm_step_correlated`, …) return (B, …) arrays as listed; the
    batch-last cores (``*_bl``) return the same quantities with the aircraft axis last
    (log_mu (r, B), x (r, n, B), P (r, n, n, B), x_comb (n, B), P_comb (n, n, B), …).

    Attributes
    ----------
    log_mu : (B, r)   log mode probabilities after the update (eq. 3.23)
    x : (B, r, n)     mode-matched posterior means
    P : (B, r, n, n)  mode-matched posterior covariances
    x_comb : (B, n)   combined estimate (eq. 3.24)
    P_comb : (B, n, n) combined covariance (eq. 3.25)
    loglik : (B, r)   log Λ_j (eq. 3.22)
    log_norm : (B,)   log Σ_j Λ_j c_j, the IMM's measurement log-likelihood
    """

    log_mu: np.ndarray
    x: np.ndarray
    P: np.ndarray
    x_comb: np.ndarray
    P_comb: np.ndarray
    loglik: np.ndarray
    log_norm: np.ndarray


# ------------------------------------------------------------------------------ batch-last cores
def imm_mix_bl(log_mu, x, P, Pi):
    """IMM steps 1–2 (eqs. 3.19–3.21), batch-last.

    Parameters
    ----------
    log_mu : (r, B); x : (r, n, B); P : (r, n, n, B)
    Pi : (r, r) shared or (r, r, B), ``Pi[i, j] = p(j | i)`` over the step

    Returns
    -------
    x0 : (r, n, B); P0 : (r, n, n, B); log_c : (r, B)
        Mixed initial conditions per mode j and log c_j, c_j = Σ_i π_ij μ_i.
    """
    r = x.shape[0]
    mu = np.exp(log_mu)
    if Pi.ndim == 2:
        c = contract_bl("ij,ib->jb", Pi, mu)  # Πᵀ μ, batch-independent (not BLAS)
        w = Pi[:, :, None] * mu[:, None, :]
    else:
        w = Pi * mu[:, None, :]
        c = w.sum(axis=0)
    pos = c > 0.0
    if pos.all():
        w /= c[None]  # μ_ij (eq. 3.19): columns sum to 1
        log_c = np.log(c)
    else:
        # a mode j with c_j = 0 exactly (only possible with zeros in Π) gets an equal mix; its
        # probability stays 0, so the choice has no effect on any output
        w = np.where(pos[None], w / np.where(pos, c, 1.0)[None], 1.0 / r)
        with np.errstate(divide="ignore"):
            log_c = np.log(c)
    x0 = np.einsum("ijb,inb->jnb", w, x)  # eq. 3.20
    P0 = np.einsum("ijb,inmb->jnmb", w, P)  # eq. 3.21 …
    if r == 2:
        # … + Σ_i μ_ij (x_i − x0_j)(x_i − x0_j)ᵀ = μ_0j μ_1j δδᵀ, δ = x_0 − x_1 (exact for two modes)
        d = x[0] - x[1]
        dd = np.einsum("nb,mb->nmb", d, d)  # exactly symmetric (d_n d_m = d_m d_n)
        P0 += (w[0] * w[1])[:, None, None, :] * dd[None]
        return x0, P0, log_c
    for i in range(r):
        for j in range(r):
            dij = x[i] - x0[j]
            P0[j] += w[i, j] * (dij[:, None, :] * dij[None, :, :])
    return x0, P0, log_c


def imm_mode_update_bl(log_c, loglik):
    """IMM step 5 in log space, batch-last: log μ_j = log Λ_j + log c_j − log Σ_i Λ_i c_i (eq. 3.23).

    Returns
    -------
    log_mu : (r, B); log_norm : (B,)
    """
    a = loglik + log_c
    if a.shape[0] == 2:
        log_norm = np.logaddexp(a[0], a[1])
    else:
        mx = a.max(axis=0)
        log_norm = mx + np.log(np.sum(np.exp(a - mx[None]), axis=0))
    return a - log_norm[None], log_norm


def imm_combine_bl(log_mu, x, P):
    """IMM step 6 (eqs. 3.24–3.25), batch-last: x̂ (n, B), P (n, n, B). Symmetric inputs give an
    exactly symmetric output."""
    mu = np.exp(log_mu)
    if x.shape[0] == 2:
        xc = np.einsum("jb,jnb->nb", mu, x)
        d = x[0] - x[1]
        Pc = np.einsum("jb,jnmb->nmb", mu, P)
        dd = np.einsum("nb,mb->nmb", d, d)
        dd *= mu[0] * mu[1]
        Pc += dd
        return xc, Pc
    xc = np.sum(mu[:, None, :] * x, axis=0)
    Pc = np.zeros(P.shape[1:])
    for j in range(x.shape[0]):
        dj = x[j] - xc
        Pc += mu[j] * (P[j] + dj[:, None, :] * dj[None, :, :])
    return xc, Pc


def imm_cycle_bl(log_mu, x, P, Pi, mode_filter) -> IMMResult:
    """One IMM cycle, batch-last: **the fast step** (the estimator's; every batched caller's).

    Steps 1–2 (:func:`imm_mix_bl`, eqs. 3.19–3.21), 3–4 the mode-matched filters from the mixed
    initial conditions (``mode_filter``, :mod:`hier_intent.inference.kalman`; eq. 3.22), 5 the mode
    update in log space (:func:`imm_mode_update_bl`, eq. 3.23), 6 the combination
    (:func:`imm_combine_bl`, eqs. 3.24–3.25). Checked against :func:`imm_step_reference` to 1e-10
    (tests/test_imm.py).

    Parameters
    ----------
    log_mu : (r, B)
        log μ_i(k − 1).
    x : (r, n, B); P : (r, n, n, B)
        Mode-matched posteriors at the previous report.
    Pi : (r, r) shared or (r, r, B)
        Π over the step, ``Pi[i, j] = p(m(k) = j | m(k − 1) = i)``.
    mode_filter : callable ``(x0 (r, n, B), P0 (r, n, n, B)) -> (x, P, loglik (r, B))``
        Predict + update of every mode-matched filter (a batch-last kernel of
        :mod:`hier_intent.inference.kalman`); ``loglik`` is log Λ_j.

    Returns
    -------
    IMMResult
        Batch-last layout.
    """
    x0, P0, log_c = imm_mix_bl(log_mu, x, P, Pi)
    xn, Pn, ll = mode_filter(x0, P0)
    lmu, lnorm = imm_mode_update_bl(log_c, ll)
    xc, Pc = imm_combine_bl(lmu, xn, Pn)
    return IMMResult(lmu, xn, Pn, xc, Pc, ll, lnorm)


def imm_cycle_correlated_bl(log_mu, x, P, Pi, A, Q, y, y_prev, idx, M, N, R, form="standard") -> IMMResult:
    """:func:`imm_cycle_bl` with the correlated-noise filter in every mode (the estimator's horizontal plane).

    Parameters
    ----------
    log_mu : (r, B); x : (r, n, B); P : (r, n, n, B)
    Pi : (r, r) or (r, r, B)
    A, Q : (r, n, n) shared or (r, n, n, B)
    y, y_prev : (m, B)
    idx : (m,) measured state components; M, N, R : (m,) or (m, B)
        See :func:`hier_intent.inference.kalman.correlated_step_bl`.
    form : {"standard", "joseph"}
    """
    def mode_filter(x0, P0):
        return correlated_step_bl(x0, P0, y, y_prev, A, Q, idx, M, N, R, form=form)[:3]

    return imm_cycle_bl(log_mu, x, P, Pi, mode_filter)


def imm_cycle_standard_bl(log_mu, x, P, Pi, A, Q, y, idx, R) -> IMMResult:
    """:func:`imm_cycle_bl` with the standard filter (white noise, y = x[idx] + v, v ~ N(0, diag R))."""
    def mode_filter(x0, P0):
        xp, Pp = predict_bl(x0, P0, A, Q)
        return standard_update_bl(xp, Pp, y, idx, R)[:3]

    return imm_cycle_bl(log_mu, x, P, Pi, mode_filter)


def imm_cycle_quantized_bl(log_mu, x, P, Pi, A, Q, y_q, R, quantum, n_cells, z_index=0) -> IMMResult:
    """:func:`imm_cycle_bl` with the quantized-measurement filter in every mode (vertical plane).

    y_q : (B,) reported altitude (NaN: no report); R, quantum, n_cells as in
    :func:`hier_intent.inference.kalman.quantized_kf_update`.
    """
    def mode_filter(x0, P0):
        xp, Pp = predict_bl(x0, P0, A, Q)
        return quantized_update_bl(xp, Pp, y_q, R, quantum, n_cells, z_index)[:3]

    return imm_cycle_bl(log_mu, x, P, Pi, mode_filter)


# ------------------------------------------------------------------------------ the reference step
def imm_step_reference(log_mu, x, P, Pi, mode_filter) -> IMMResult:
    """One IMM cycle of one aircraft, written equation by equation: **the reference step**.

    The oracle of the fast step :func:`imm_cycle_bl` (tests/test_imm.py); plain loops over the
    modes, no layout tricks, no special cases for two modes::

        c_j   = Σ_i π_ij μ_i,   μ_ij = π_ij μ_i / c_j                              (3.19)
        x̂_0j  = Σ_i μ_ij x̂_i                                                        (3.20)
        P_0j  = Σ_i μ_ij [P_i + (x̂_i − x̂_0j)(x̂_i − x̂_0j)ᵀ]                            (3.21)
        x̂_j, P_j, log Λ_j = mode-matched filter j from (x̂_0j, P_0j)                 (3.22)
        log μ_j = log Λ_j + log c_j − log Σ_i Λ_i c_i                               (3.23)
        x̂ = Σ_j μ_j x̂_j,   P = Σ_j μ_j [P_j + (x̂_j − x̂)(x̂_j − x̂)ᵀ]                    (3.24–3.25)

    A mode with c_j = 0 (only with zeros in Π) gets the equal mix 1 / r, as in :func:`imm_mix_bl`.

    Parameters
    ----------
    log_mu : (r,)
        log μ_i(k − 1).
    x : (r, n); P : (r, n, n)
        Mode-matched posteriors at the previous report.
    Pi : (r, r)
        ``Pi[i, j] = p(m(k) = j | m(k − 1) = i)`` over the step.
    mode_filter : callable ``(j, x0_j (n,), P0_j (n, n)) -> (x_j (n,), P_j (n, n), log Λ_j float)``
        Predict + update of mode j's filter.

    Returns
    -------
    IMMResult
        Unbatched: log_mu (r,), x (r, n), P (r, n, n), x_comb (n,), P_comb (n, n), loglik (r,),
        log_norm (float).
    """
    log_mu, x, P, Pi = (np.asarray(a, float) for a in (log_mu, x, P, Pi))
    r = len(log_mu)
    mu = np.exp(log_mu)
    c = np.array([sum(Pi[i, j] * mu[i] for i in range(r)) for j in range(r)])
    xs, Ps, ll = [], [], np.zeros(r)
    for j in range(r):
        w = [Pi[i, j] * mu[i] / c[j] if c[j] > 0 else 1.0 / r for i in range(r)]
        x0 = sum(w[i] * x[i] for i in range(r))
        P0 = sum(w[i] * (P[i] + np.outer(x[i] - x0, x[i] - x0)) for i in range(r))
        xj, Pj, ll[j] = mode_filter(j, x0, P0)
        xs.append(np.asarray(xj, float))
        Ps.append(np.asarray(Pj, float))
    with np.errstate(divide="ignore"):
        a = ll + np.log(c)
    log_norm = float(a.max() + np.log(np.sum(np.exp(a - a.max()))))
    lmu = a - log_norm
    m = np.exp(lmu)
    xc = sum(m[j] * xs[j] for j in range(r))
    Pc = sum(m[j] * (Ps[j] + np.outer(xs[j] - xc, xs[j] - xc)) for j in range(r))
    return IMMResult(lmu, np.array(xs), np.array(Ps), xc, Pc, ll, log_norm)


# ------------------------------------------------------------------------------ leading-batch API
def _lead_to_bl(log_mu, x, P):
    return (np.ascontiguousarray(np.asarray(log_mu, float).T), np.ascontiguousarray(np.moveaxis(x, 0, -1)),
            np.ascontiguousarray(np.moveaxis(P, 0, -1)))


def _mats_bl(M):
    """(r, n, n) shared stays; (B, r, n, n) → (r, n, n, B)."""
    M = np.asarray(M, float)
    return M if M.ndim == 3 else np.ascontiguousarray(np.moveaxis(M, 0, -1))


def _pi_bl(Pi):
    """Π (r, r) shared stays; (B, r, r) → (r, r, B)."""
    Pi = np.asarray(Pi, float)
    return Pi if Pi.ndim == 2 else np.moveaxis(Pi, 0, -1)


def _vec_bl(v):
    v = np.asarray(v, float)
    return v if v.ndim <= 1 else np.ascontiguousarray(v.T)


def _res_to_lead(res: IMMResult) -> IMMResult:
    mv = lambda a: np.ascontiguousarray(np.moveaxis(a, -1, 0))  # noqa: E731
    return IMMResult(mv(res.log_mu), mv(res.x), mv(res.P), mv(res.x_comb), mv(res.P_comb), mv(res.loglik),
                     res.log_norm)


def imm_mix(log_mu, x, P, Pi):
    """IMM steps 1–2: mixing probabilities and mixed initial conditions (eqs. 3.19–3.21).

    Parameters
    ----------
    log_mu : (B, r)
        log μ_i(k).
    x : (B, r, n); P : (B, r, n, n)
        Mode-matched posteriors at k.
    Pi : (r, r) or (B, r, r)
        Π over the step, ``Pi[..., i, j] = p(j | i)``.

    Returns
    -------
    x0 : (B, r, n); P0 : (B, r, n, n); log_c : (B, r)
        Mixed initial conditions for each mode j and log c_j (the predicted mode probabilities).
    """
    lm, xb, Pb = _lead_to_bl(log_mu, x, P)
    x0, P0, log_c = imm_mix_bl(lm, xb, Pb, _pi_bl(Pi))
    return np.moveaxis(x0, -1, 0), np.moveaxis(P0, -1, 0), log_c.T


def imm_mode_update(log_c, loglik):
    """IMM step 5 in log space (eq. 3.23); (B, r) inputs. Returns log μ (B, r) and log norm (B,)."""
    lmu, ln = imm_mode_update_bl(np.asarray(log_c, float).T, np.asarray(loglik, float).T)
    return lmu.T, ln


def imm_combine(log_mu, x, P):
    """IMM step 6: combined estimate (B, n) and covariance (B, n, n) with the spread term (eqs. 3.24–3.25)."""
    lm, xb, Pb = _lead_to_bl(log_mu, x, P)
    xc, Pc = imm_combine_bl(lm, xb, Pb)
    return np.moveaxis(xc, -1, 0), np.moveaxis(Pc, -1, 0)


def imm_step_correlated(log_mu, x, P, Pi, A, Q, y, y_prev, C, M, N, R, form: str = "standard") -> IMMResult:
    """One IMM cycle with the time-correlated measurement filter in every mode (horizontal plane).

    Parameters
    ----------
    log_mu : (B, r); x : (B, r, n); P : (B, r, n, n)
        IMM state at the previous report.
    Pi : (r, r) or (B, r, r)
        Π over the step.
    A, Q : (r, n, n) or (B, r, n, n)
        Stacked mode transitions and process noise covariances over the step.
    y, y_prev : (B, m)
        This and the previous report (NaN components masked).
    C : (m, n) selection matrix; M, N, R : (m,) or (B, m)
        Measurement model (see :func:`hier_intent.inference.kalman.correlated_kf_step`).
    form : {"standard", "joseph"}

    Returns
    -------
    IMMResult (leading batch axis)
    """
    lm, xb, Pb = _lead_to_bl(log_mu, x, P)
    res = imm_cycle_correlated_bl(lm, xb, Pb, _pi_bl(Pi), _mats_bl(A), _mats_bl(Q), _vec_bl(y), _vec_bl(y_prev),
                                  selection_index(C), _vec_bl(M), _vec_bl(N), _vec_bl(R), form=form)
    return _res_to_lead(res)


def imm_step_standard(log_mu, x, P, Pi, A, Q, y, C, R) -> IMMResult:
    """One IMM cycle with the standard filter in every mode (white measurement noise, diag R (m,) or (B, m)).

    The filterpy-comparable problem (e.g. CV / Wiener acceleration with 2-D position measurements);
    a layout adapter of :func:`imm_cycle_standard_bl` (the fast step). Parameters as in
    :func:`imm_step_correlated`; NaN components of y are masked.
    """
    lm, xb, Pb = _lead_to_bl(log_mu, x, P)
    res = imm_cycle_standard_bl(lm, xb, Pb, _pi_bl(Pi), _mats_bl(A), _mats_bl(Q), _vec_bl(y), selection_index(C),
                                _vec_bl(R))
    return _res_to_lead(res)


def imm_step_quantized(log_mu, x, P, Pi, A, Q, y_q, c, R, quantum, n_cells) -> IMMResult:
    """One IMM cycle with the quantized-measurement filter in every mode (vertical plane).

    Parameters
    ----------
    y_q : (B,)
        Reported (quantized) altitude, NaN for none.
    c : (n,) unit vector of the measured component; R : float (m²); quantum : float (m); n_cells : int
        See :func:`hier_intent.inference.kalman.quantized_kf_update`.
    others
        As in :func:`imm_step_correlated`.
    """
    lm, xb, Pb = _lead_to_bl(log_mu, x, P)
    zi = int(selection_index(np.asarray(c, float)[None])[0])
    res = imm_cycle_quantized_bl(lm, xb, Pb, _pi_bl(Pi), _mats_bl(A), _mats_bl(Q), np.asarray(y_q, float), R, quantum,
                                 n_cells, zi)
    return _res_to_lead(res)
