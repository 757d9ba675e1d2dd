"""GTSAM smoothing of mode change points (MCPs), and an exact hybrid check of the IMM + CUSUM modes.

A CUSUM change point (thesis alg. 1, :mod:`hier_intent.inference.changepoints`) is declared a few reports after
the maneuver began, and its state is the *filtered* IMM estimate at the CUSUM's change time k_c
(eq. 3.77). This module re-estimates every MCP from the reports around it with a factor graph
(GTSAM, imported here only):

* **window** — the accepted reports from t_s = max(k_c − ``lag_s``, the previous MCP's change time
  in the plane, the last (re)initialisation) to the detection time t_d (plus ``lead_s``, default 0,
  bounded by the next MCP's change time). Rejected reports (duplicate time, out of order, outlier,
  bad time, no position — :class:`hier_intent.inference.estimation.ReportStatus`) are skipped exactly as the
  filter skipped them; NaN components give no factor.
* **variables** — one state per report, horizontal [ξ, ξ̇, ξ̈, η, η̇, η̈] or vertical [z, ż], as
  corrections δ_j = x_j − x̄_j to the IMM's filtered estimates x̄_j (the problem is linear, so this
  is exact and keeps the numbers small).
* **prior** — the IMM's combined estimate and covariance at t_s (eqs. 3.24–3.25).
* **motion factors** — the IMM's own mode models (:class:`hier_intent.inference.imm.MotionModel`):
  x_j − A_m(dt) x_{j−1} ~ N(0, Q_m(dt) + ε I), the old mode m_old on the steps that end at or
  before the change time τ, the new mode after it (so x(τ) is the last state of the old mode:
  the first report in the new mode of :mod:`hier_intent.learning.experiments.mode_detection`, whose rates hold over
  [t_k, t_{k+1}); the report before ``TrueTrajectory.maneuver_starts`` in the simulator's records,
  whose rates are the ones reached at t_k). The
  discrete Wiener models have a singular Q (one noise input per axis, and CV/CH reset ξ̈/ż to
  zero); a graph of state variables needs a proper density per step, so ε = ``regularization``
  (1e-4 SI units², i.e. 1 cm, 1 cm/s, 1 cm/s² per step) is added. Its effect on the smoothed
  states is below 1 cm (tests/test_smoothing.py, against the exact ε = 0 posterior); much smaller
  ε makes the system too stiff for GTSAM's Cholesky-based ``Marginals`` (below ≈ 1e-6 it reports
  an indeterminate system).
* **horizontal ADS-B factors, differenced form** (docs/thesis.md §3): with the Gauss–Markov error
  v_c(k) = M v_c(k−1) + n(k),

      y*(k) = y(k) − M y(k−1) = C x(k) − M C x(k−1) + e(k),   Var e = N + R + M R Mᵀ (diagonal),

  a binary factor on (x(k−1), x(k)) per report (M = a^(dt/T), N = σ_rad² (1 − M²)). Because both
  states are variables, the process/measurement cross-covariance H of Petovello's filter (which
  comes from substituting x(k−1) = A⁻¹(x(k) − B w)) does not arise. For the components with R = 0
  (ADS-B position, and the simulated velocity errors) this is exact — it is the augmented model
  with the error states eliminated (e(k) = y(k) − C x(k)). With the thesis's artificial white
  velocity noise R = 0.6² (m/s)² it neglects, as the filter does, the MA(1) correlation −M R
  between consecutive differenced residuals. The graph uses R = 0 on velocity by default
  (``velocity_white_var``; the error model of table 3.1), so its velocity factors are exact too.
* **altitude factors** — the 25 ft quantized report as a Gaussian z(k) = y_q(k) + v,
  Var v = R_v + Δ²/12 (the variance of the white noise plus the uniform rounding error); the
  IMM uses Duan's cell filter instead. The per-flight Laplace bias is not observable from the
  altitude alone and is, as in the filter, not modelled.

Solving: the graph is linear-Gaussian; it is a :class:`gtsam.GaussianFactorGraph` of
:class:`gtsam.JacobianFactor` s, eliminated by GTSAM into a Bayes net (the MAP = the posterior
mean); :class:`gtsam.Marginals` gives the covariance of x(τ).

Change time, candidates τ ∈ [k_c − ``search_before_s``, k_c + ``search_after_s``] inside the
window, two scores (``horizontal_method`` / ``vertical_method``):

* ``"rate"`` (default, both planes; :func:`_smooth_rate`) — the modes are *defined* by thresholds
  on the rates (|ψ̇| > 1.5 °/s, |ż| > 200 ft/min: ``hier_intent.model.mode_from_rates``). A graph
  with one rate model on every step (horizontally the IMM's CT, vertically [z, ż, z̈] with white
  jerk — ADS-B reports no vertical rate, the quantized altitude is all there is — q by the
  graph's log-evidence over a grid) gives the smoothed rate marginals; τ maximises the probability
  of the one-switch segmentation, Σ_{j≤τ} log P(rate_j on the old side) + Σ_{j>τ} log P(new side).
* ``"evidence"`` — the log marginal likelihood of the window's reports given τ,

      log p(y | τ) = Σ_f log c_f − E(x*) − log p(x* | y),

  (c_f the normalisers of the factors, E the graph error at the optimum x*, log p(x* | y) the
  eliminated Bayes net's log density there) plus the mode chain's log prior of the one-switch mode
  sequence (Π(dt), eq. 3.18).

The refined change time is the MAP τ (``estimate="map"``, default) or the posterior mean over τ
(``"mean"``, with the state as the posterior mixture's mean and covariance); the state is the
IMM-mode graph's (old mode up to τ, new after) smoothed state at τ. docs/smoothing.md has the
figures of both scores.

The switch filtered/smoothed (:class:`MCPSource`): per flight :func:`mcps_for` /
:func:`smooth_mcps`; for learning :func:`smoothed_mcp_table` (an ``MCPTable`` for
``NavigationModelLearner.fit``).

Exact hybrid check (:func:`hybrid_mode_check`): a :class:`gtsam.HybridGaussianFactorGraph` with
a discrete mode M_j per step (the same Markov chain Π(dt), the IMM's μ at the window start as the
first step's prior), the motion model as a :class:`gtsam.HybridGaussianConditional` (normalised
per mode) and the same measurement factors, eliminated incrementally by
:class:`gtsam.HybridGaussianISAM` (pruned to ``max_leaves`` mode hypotheses; without pruning for
windows of ≤ ``exact_steps`` steps, which is exact and is tested against brute-force enumeration).
Its MAP mode sequence (the discrete MPE of p(M | y), the continuous states integrated out) is
compared with the IMM argmax and the CUSUM segmentation.

Reference: :func:`rts_smoother`, a Rauch–Tung–Striebel smoother for linear-Gaussian chains with
white measurements; the GTSAM chain solver :func:`solve_chain` equals it to 1e-6 (tests).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from hier_intent.model import CD_VERTICAL_SPEED_THRESHOLD, CT_TURN_RATE_THRESHOLD, ModeChangePoint

from .changepoints import mcp_kind
from .estimation import EstimatorConfig, ReportStatus, TrackEstimate
from .imm import MotionModel

__all__ = [
    "MCPSource",
    "SmootherConfig",
    "ChainMeasurement",
    "LinearChain",
    "ChainSolution",
    "solve_chain",
    "chain_factors",
    "marginal_qr",
    "log_new_side",
    "rts_smoother",
    "SmoothedMCP",
    "smooth_mcp",
    "smooth_track_mcps",
    "smooth_mcps",
    "mcps_for",
    "HybridCheck",
    "hybrid_mode_check",
    "hybrid_chain_map",
    "report_arrays",
    "window_chain",
    "mcp_position_3d",
    "smoothed_mcp_table",
]

_ACCEPTED = (ReportStatus.UPDATED, ReportStatus.INITIALISED, ReportStatus.REINIT_GAP,
             ReportStatus.REINIT_JUMP, ReportStatus.PREDICTED)
_INIT = (ReportStatus.INITIALISED, ReportStatus.REINIT_GAP, ReportStatus.REINIT_JUMP)
_LOG_2PI = float(np.log(2.0 * np.pi))


class MCPSource(str, Enum):
    """Where the MCPs used for learning and online inference come from.

    ``FILTERED`` — the CUSUM's MCPs as declared, state = the filtered IMM estimate at k_c (thesis);
    ``SMOOTHED`` — the same MCPs re-estimated by :func:`smooth_mcps` (state smoothed over the
    window, change time refined).
    """

    FILTERED = "filtered"
    SMOOTHED = "smoothed"


@dataclass(frozen=True)
class SmootherConfig:
    """Settings of the MCP smoother.

    Attributes
    ----------
    estimator : EstimatorConfig
        The estimator whose MCPs are smoothed: motion models, mode chains, measurement models
        (the graph uses the same). Must be the configuration the :class:`TrackEstimate` came from.
    lag_s : float, s
        The window starts at most this long before k_c (30 s).
    search_before_s, search_after_s : float, s
        Candidate change times τ ∈ [k_c − before, k_c + after] (10 s, 5 s: the CUSUM's k_c lags
        the true change, docs/thesis.md §4).
    lead_s : float, s
        Reports after the detection time added to the window (0: the MCP is smoothed with the data
        available when it is declared, so the online path can use it as well).
    refine_change_time : bool
        False: τ = k_c, smoothing only.
    refine_planes : tuple of str
        Planes whose change times are refined (the others are smoothed at k_c). Default both.
    vertical_method, horizontal_method : {"rate", "evidence"}
        How a change time is refined. ``"rate"`` (default): from the smoothed rate (ż, ψ̇) and the
        modes' definition |ż| > 200 ft/min, |ψ̇| > 1.5 °/s (:func:`_smooth_rate`). ``"evidence"``:
        the log-evidence log p(y | τ) + log p(τ) of the IMM-mode graphs. Vertically the IMM's CH
        (random-walk altitude) and CD (white vertical acceleration) let CD explain level flight and
        slow descents below the threshold, so the evidence puts τ at the start of any slow descent;
        horizontally CT starts where the acceleration starts, before the 1.5 °/s crossing. On the
        simulated airport flights "rate" has the lower errors in both planes (docs/smoothing.md).
    turn_rate_q : float or tuple of float
        q of the CT model of the horizontal rate graph ((m/s²)² per step, as the IMM's q_CT = 1);
        several: empirical Bayes as ``rate_q``.
    rate_model : {"jerk", "cd"}
        Rate-smoothing model of ``"rate"``: [z, ż, z̈] with white jerk (default; the simulator's
        vertical speed ramps smoothly), or the IMM's 2-state CD model (white vertical acceleration).
    rate_q : float or tuple of float
        Process noise q of the rate model: the variance per step of the z̈ increment ((m/s²)², white
        jerk, ``"jerk"``) or of the ż increment ((m/s)², ``"cd"``); several values: per window the one
        with the largest log-evidence p(y | q) (empirical Bayes). Default the half-decade grid
        3e-4 … 1 (increment s.d. 0.017 … 1 m/s² per second).
    rate_acc_sd : float, m/s²
        Prior s.d. of z̈ at the window start (``"jerk"``; the IMM has no z̈).
    estimate : {"map", "mean"}
        MAP change time and the state at it, or the posterior mean over τ (mixture moments).
    regularization : float, SI units²
        ε added to every Q(dt) (see the module docstring).
    velocity_white_var : float or None, (m/s)²
        White velocity noise R of the horizontal factors. Default 0: the ADS-B error model (table 3.1)
        has Gauss–Markov velocity errors only; the thesis's 0.6 m/s white noise is artificial filter
        noise that keeps the IMM's covariance honest across mode mixing, which the fixed-mode graph
        does not do (with it, the turn start-time refinement is lost: docs/smoothing.md). None: the
        estimator's value.
    min_window_steps : int
        Windows with fewer steps leave the MCP as filtered (flagged ``smoothed=False``).
    """

    estimator: EstimatorConfig = field(default_factory=EstimatorConfig.thesis)
    lag_s: float = 30.0
    search_before_s: float = 10.0
    search_after_s: float = 5.0
    lead_s: float = 0.0
    refine_change_time: bool = True
    refine_planes: tuple = ("horizontal", "vertical")
    estimate: str = "map"
    regularization: float = 1e-4
    velocity_white_var: float | None = 0.0
    min_window_steps: int = 2
    vertical_method: str = "rate"
    horizontal_method: str = "rate"
    turn_rate_q: float | tuple = (0.01, 0.03, 0.1, 0.3, 1.0)
    rate_model: str = "jerk"
    rate_q: float | tuple = (3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0)
    rate_acc_sd: float = 0.5

    def __post_init__(self):
        for name in ("lag_s", "search_before_s", "search_after_s", "lead_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and ≥ 0, got {v}")
        if self.estimate not in ("map", "mean"):
            raise ValueError(f"estimate must be 'map' or 'mean', got {self.estimate!r}")
        if not (np.isfinite(self.regularization) and self.regularization > 0):
            raise ValueError(f"regularization must be > 0 (the motion factors need a proper density), "
                             f"got {self.regularization}")
        if self.velocity_white_var is not None and not self.velocity_white_var >= 0:
            raise ValueError(f"velocity_white_var must be ≥ 0, got {self.velocity_white_var}")
        if not set(self.refine_planes) <= {"horizontal", "vertical"}:
            raise ValueError(f"refine_planes must name 'horizontal' / 'vertical', got {self.refine_planes}")
        if self.vertical_method not in ("rate", "evidence"):
            raise ValueError(f"vertical_method must be 'rate' or 'evidence', got {self.vertical_method!r}")
        if self.horizontal_method not in ("rate", "evidence"):
            raise ValueError(f"horizontal_method must be 'rate' or 'evidence', got {self.horizontal_method!r}")
        tq = np.atleast_1d(np.asarray(self.turn_rate_q, float))
        if tq.ndim != 1 or tq.size == 0 or not np.all(np.isfinite(tq) & (tq > 0)):
            raise ValueError(f"turn_rate_q must be one or more finite values > 0, got {self.turn_rate_q}")
        if self.rate_model not in ("jerk", "cd"):
            raise ValueError(f"rate_model must be 'jerk' or 'cd', got {self.rate_model!r}")
        rq = np.atleast_1d(np.asarray(self.rate_q, float))
        if rq.ndim != 1 or rq.size == 0 or not np.all(np.isfinite(rq) & (rq > 0)):
            raise ValueError(f"rate_q must be one or more finite values > 0, got {self.rate_q}")
        if not (np.isfinite(self.rate_acc_sd) and self.rate_acc_sd > 0):
            raise ValueError(f"rate_acc_sd must be > 0, got {self.rate_acc_sd}")
        if int(self.min_window_steps) < 1:
            raise ValueError(f"min_window_steps must be ≥ 1, got {self.min_window_steps}")


# ====================================================================== linear-Gaussian chain engine
@dataclass
class ChainMeasurement:
    """One measurement factor of a chain: y = H x_j + H_prev x_{j−1} + e, e ~ N(0, diag R).

    Attributes
    ----------
    j : int
        State index (≥ 1 when ``H_prev`` is given).
    H : (m, n); y : (m,); R : (m,) variances > 0
    H_prev : (m, n) or None
    """

    j: int
    H: np.ndarray
    y: np.ndarray
    R: np.ndarray
    H_prev: np.ndarray | None = None


@dataclass
class LinearChain:
    """A linear-Gaussian chain x_0 ~ N(m0, P0), x_j = A_j x_{j−1} + w_j, w_j ~ N(0, Q_j), j = 1..L.

    Attributes
    ----------
    m0 : (n,); P0 : (n, n) SPD
    A : (L, n, n); Q : (L, n, n) SPD
    meas : list of ChainMeasurement
    x_ref : (L+1, n) or None
        Reference trajectory: the graph's variables are δ_j = x_j − x_ref_j (default: the prior
        mean propagated by A).
    """

    m0: np.ndarray
    P0: np.ndarray
    A: np.ndarray
    Q: np.ndarray
    meas: list
    x_ref: np.ndarray | None = None

    @property
    def L(self) -> int:
        return int(self.A.shape[0])

    @property
    def n(self) -> int:
        return int(self.m0.shape[0])


@dataclass
class ChainSolution:
    """GTSAM solution of a :class:`LinearChain`.

    Attributes
    ----------
    x : (L+1, n)
        Smoothed means E[x_j | all y] (= the MAP).
    cov : dict int → (n, n)
        Marginal covariances (GTSAM ``Marginals``) of the requested states.
    log_evidence : float
        log p(y) (nats).
    error : float
        Graph error ½ Σ ‖whitened residual‖² at the optimum.
    """

    x: np.ndarray
    cov: dict
    log_evidence: float
    error: float


def _chol_info(S, what):
    try:
        return np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        raise ValueError(f"{what} is not positive definite") from None


def chain_factors(chain: LinearChain):
    """GTSAM factors of a linear-Gaussian chain (:class:`LinearChain`), in deviations δ_j = x_j − x̄_j.

    Parameters
    ----------
    chain : LinearChain

    Returns
    -------
    X : list of L + 1 GTSAM keys
    xr : (L + 1, n)
        Reference trajectory x̄ (``chain.x_ref``, or the prior mean propagated through A).
    factors : list of gtsam.JacobianFactor
        Prior, motion and measurement factors (whitened).
    logc : float
        Σ log c_f of the factors' Gaussian normalising constants (for the log-evidence).
    """
    import gtsam

    n, L = chain.n, chain.L
    xr = chain.x_ref
    if xr is None:
        xr = np.empty((L + 1, n))
        xr[0] = chain.m0
        for j in range(1, L + 1):
            xr[j] = chain.A[j - 1] @ xr[j - 1]
    X = [gtsam.symbol("x", j) for j in range(L + 1)]
    factors = []
    logc = 0.0
    unit = gtsam.noiseModel.Unit.Create(n)
    Lp = _chol_info(chain.P0, "prior covariance P0")
    Lpi = np.linalg.inv(Lp)  # whitening: ‖L⁻¹ r‖² = rᵀ P⁻¹ r (JacobianFactor takes diagonal noise models)
    factors.append(gtsam.JacobianFactor(X[0], Lpi, Lpi @ (chain.m0 - xr[0]), unit))
    logc -= 0.5 * (n * _LOG_2PI) + np.sum(np.log(np.diag(Lp)))
    for j in range(1, L + 1):
        A, Q = chain.A[j - 1], chain.Q[j - 1]
        Lq = _chol_info(Q, f"process noise Q of step {j}")
        Lqi = np.linalg.inv(Lq)
        b = A @ xr[j - 1] - xr[j]  # δ_j − A δ_{j−1} = A x̄_{j−1} − x̄_j + w_j
        factors.append(gtsam.JacobianFactor(X[j], Lqi, X[j - 1], -Lqi @ A, Lqi @ b, unit))
        logc -= 0.5 * (n * _LOG_2PI) + np.sum(np.log(np.diag(Lq)))
    for mz in chain.meas:
        f, lc = _meas_factor(gtsam, X, xr, mz)
        factors.append(f)
        logc += lc
    return X, xr, factors, logc


def _meas_factor(gtsam, X, xr, mz: ChainMeasurement):
    R = np.asarray(mz.R, float)
    if np.any(~(R > 0)):
        raise ValueError("measurement variances must be > 0")
    y = np.asarray(mz.y, float)
    b = y - mz.H @ xr[mz.j]
    noise = gtsam.noiseModel.Diagonal.Variances(R)
    if mz.H_prev is not None:
        b = b - mz.H_prev @ xr[mz.j - 1]
        f = gtsam.JacobianFactor(X[mz.j], np.asarray(mz.H, float), X[mz.j - 1], np.asarray(mz.H_prev, float), b, noise)
    else:
        f = gtsam.JacobianFactor(X[mz.j], np.asarray(mz.H, float), b, noise)
    return f, -0.5 * (len(R) * _LOG_2PI + np.sum(np.log(R)))


def _solve_factors(X, xr, factors, logc, marginal_at=()):
    import gtsam

    g = gtsam.GaussianFactorGraph()
    for f in factors:
        g.push_back(f)
    order = gtsam.Ordering()
    for k in X:
        order.push_back(k)
    bn = g.eliminateSequential(order)  # Cholesky (QR's R may have negative diagonals: no log-density)
    sol = bn.optimize()
    err = float(g.error(sol))
    log_ev = float(logc - err - bn.logProbability(sol))
    x = np.array([sol.at(k) for k in X]) + xr
    cov = {}
    if len(marginal_at):
        try:
            mg = gtsam.Marginals(g, sol)
            cs = [mg.marginalCovariance(X[j]) for j in marginal_at]
        except RuntimeError:  # GTSAM's Cholesky found the system too stiff (tiny ε): QR route
            cs = [marginal_qr(g, X, j) for j in marginal_at]
        for j, c in zip(marginal_at, cs):
            cov[int(j)] = 0.5 * (c + c.T)
    return ChainSolution(x, cov, log_ev, err)


def marginal_qr(g, X, j):
    """Marginal covariance of X[j] by QR elimination with X[j] last.

    p(x_j) is the last conditional, N(·, (RᵀR)⁻¹) (whitened R): the same quantity as
    ``gtsam.Marginals``, numerically more robust (the fallback of :func:`solve_chain` when GTSAM's
    Cholesky finds the system too stiff).

    Parameters
    ----------
    g : gtsam.GaussianFactorGraph
    X : list of GTSAM keys
    j : int
        Index of the variable in ``X``.

    Returns
    -------
    (n, n) ndarray
    """
    import gtsam

    order = gtsam.Ordering()
    for i, k in enumerate(X):
        if i != j:
            order.push_back(k)
    order.push_back(X[j])
    bn = g.eliminateSequential(order, gtsam.EliminateQR)
    c = bn.at(bn.size() - 1)
    Ri = np.linalg.inv(np.asarray(c.R()))
    sig = np.asarray(c.get_model().sigmas()) if c.get_model() is not None else np.ones(Ri.shape[0])
    Ri = Ri * sig[None, :]
    return Ri @ Ri.T


def solve_chain(chain: LinearChain, marginal_at=()) -> ChainSolution:
    """Smooth a linear-Gaussian chain with GTSAM (GaussianFactorGraph elimination + Marginals).

    Parameters
    ----------
    chain : LinearChain
    marginal_at : iterable of int
        States whose marginal covariance is returned (``"all"`` for every state).

    Returns
    -------
    ChainSolution
    """
    X, xr, factors, logc = chain_factors(chain)
    if isinstance(marginal_at, str):
        if marginal_at != "all":
            raise ValueError(f"marginal_at must be indices or 'all', got {marginal_at!r}")
        marginal_at = range(chain.L + 1)
    return _solve_factors(X, xr, factors, logc, tuple(marginal_at))


def rts_smoother(m0, P0, A, Q, meas):
    """Reference Kalman filter + Rauch–Tung–Striebel smoother (numpy) for white measurements.

    Parameters
    ----------
    m0 : (n,); P0 : (n, n)
    A, Q : (L, n, n)
        x_j = A_j x_{j−1} + w_j, Cov w_j = Q_j (Q_j PSD; every predicted covariance must be
        invertible, e.g. Q_j SPD, or a lag-augmented state with a PD filtered covariance).
    meas : list of ChainMeasurement
        Unary measurements only (``H_prev`` None); several per state are applied in turn.

    Returns
    -------
    xs : (L+1, n); Ps : (L+1, n, n); log_evidence : float
        Smoothed means, covariances and log p(y) (prediction-error decomposition).
    """
    m0 = np.asarray(m0, float)
    L, n = A.shape[0], m0.shape[0]
    by_j = {}
    for mz in meas:
        if mz.H_prev is not None:
            raise ValueError("rts_smoother takes unary measurements only (augment the state for lagged ones)")
        by_j.setdefault(int(mz.j), []).append(mz)
    xf = np.empty((L + 1, n))
    Pf = np.empty((L + 1, n, n))
    xp = np.empty((L + 1, n))
    Pp = np.empty((L + 1, n, n))
    ll = 0.0
    x, P = m0.copy(), np.asarray(P0, float).copy()
    for j in range(L + 1):
        if j > 0:
            x = A[j - 1] @ x
            P = A[j - 1] @ P @ A[j - 1].T + Q[j - 1]
        xp[j], Pp[j] = x, P
        for mz in by_j.get(j, []):
            H = np.asarray(mz.H, float)
            S = H @ P @ H.T + np.diag(mz.R)
            r = np.asarray(mz.y, float) - H @ x
            Ls = np.linalg.cholesky(S)
            z = np.linalg.solve(Ls, r)
            ll += -0.5 * (z @ z) - np.sum(np.log(np.diag(Ls))) - 0.5 * len(r) * _LOG_2PI
            K = np.linalg.solve(S, H @ P).T
            x = x + K @ r
            IKH = np.eye(n) - K @ H
            P = IKH @ P @ IKH.T + K @ np.diag(mz.R) @ K.T  # Joseph form
        xf[j], Pf[j] = x, P
    xs = xf.copy()
    Ps = Pf.copy()
    for j in range(L - 1, -1, -1):
        G = np.linalg.solve(Pp[j + 1], A[j] @ Pf[j]).T  # G = P_f Aᵀ P_p⁻¹
        xs[j] = xf[j] + G @ (xs[j + 1] - xp[j + 1])
        Ps[j] = Pf[j] + G @ (Ps[j + 1] - Pp[j + 1]) @ G.T
        Ps[j] = 0.5 * (Ps[j] + Ps[j].T)
    return xs, Ps, ll


# ====================================================================== reports and windows
def report_arrays(track, estimate: TrackEstimate) -> dict:
    """The report columns of one flight aligned with its estimate.

    Parameters
    ----------
    track : hier_intent.io.Track, DataFrame or mapping
        The reports the estimate was computed from (same rows, same order): a ``Track``, a table
        with ``east_m``, ``north_m``, ``alt_m`` and optional ``v_east_mps``, ``v_north_mps``, or a
        dict with keys ``east``, ``north``, ``alt``, optional ``v_east``, ``v_north``.
    estimate : TrackEstimate

    Returns
    -------
    dict of (K,) arrays ``t`` (the estimate's times), ``east``, ``north``, ``alt``, ``v_east``, ``v_north``.

    Raises
    ------
    ValueError
        If the lengths differ or a column is missing.
    """
    if hasattr(track, "east") and hasattr(track, "v_north"):
        cols = {"east": track.east, "north": track.north, "alt": track.alt, "v_east": track.v_east,
                "v_north": track.v_north}
    elif isinstance(track, dict) and "east" in track:
        K = len(track["east"])
        cols = {k: track.get(k, np.full(K, np.nan)) for k in ("east", "north", "alt", "v_east", "v_north")}
    else:
        keys = track.columns if hasattr(track, "columns") else track.keys()
        for c in ("east_m", "north_m", "alt_m"):
            if c not in keys:
                raise ValueError(f"track is missing column {c!r}")
        K = len(track["east_m"])
        nanv = np.full(K, np.nan)
        cols = {"east": track["east_m"], "north": track["north_m"], "alt": track["alt_m"],
                "v_east": track["v_east_mps"] if "v_east_mps" in keys else nanv,
                "v_north": track["v_north_mps"] if "v_north_mps" in keys else nanv}
    out = {k: np.asarray(v, float) for k, v in cols.items()}
    K = len(estimate.t)
    for k, v in out.items():
        if v.shape != (K,):
            raise ValueError(f"track column {k} has shape {v.shape}, the estimate has {K} reports")
    out["t"] = np.asarray(estimate.t, float)
    return out


@dataclass
class _Window:
    rows: np.ndarray      # estimate rows of the window's states (accepted reports, time order)
    t: np.ndarray         # their times
    j_change: int         # index of the CUSUM k_c in the window
    j_detect: int


def _accepted(estimate: TrackEstimate):
    st = np.asarray(estimate.status)
    acc = np.flatnonzero(np.isin(st, [int(s) for s in _ACCEPTED]))
    ta = np.asarray(estimate.t, float)[acc]
    if np.any(np.diff(ta) <= 0):
        raise ValueError("accepted reports of the estimate are not in strictly increasing time")
    is_init = np.isin(st[acc], [int(s) for s in _INIT])
    return acc, ta, is_init


def _locate(ta, t, what):
    i = int(np.searchsorted(ta, t))
    for c in (i, i - 1):
        if 0 <= c < len(ta) and abs(ta[c] - t) <= 1e-6 * max(1.0, abs(t)):
            return c
    raise ValueError(f"the MCP's {what} {t} is not the time of an accepted report of the estimate")


def _plan_window(acc, ta, is_init, mcp, t_lo, t_hi, cfg: SmootherConfig) -> _Window:
    ic = _locate(ta, mcp.t_change, "change time")
    idt = _locate(ta, mcp.t_detect, "detection time")
    if idt < ic:
        raise ValueError("the MCP's detection time precedes its change time")
    inits = np.flatnonzero(is_init)
    i_init = int(inits[inits <= ic].max()) if np.any(inits <= ic) else 0
    t_start = max(mcp.t_change - cfg.lag_s, t_lo)
    i_s = max(i_init, int(np.searchsorted(ta, t_start - 1e-9, side="left")))
    i_s = min(i_s, ic)
    t_end = max(min(mcp.t_detect + cfg.lead_s, t_hi), mcp.t_detect)
    i_e = max(int(np.searchsorted(ta, t_end + 1e-9, side="right")) - 1, idt)
    later = inits[inits > ic]
    if len(later):
        i_e = min(i_e, int(later.min()) - 1)
        if i_e < idt:
            raise ValueError("the estimator re-initialised between the MCP's change and detection times")
    sl = slice(i_s, i_e + 1)
    return _Window(acc[sl], ta[sl], ic - i_s, idt - i_s)


def _h_meas_arrays(rep, cfg: SmootherConfig):
    hm = cfg.estimator.h_meas
    if hm.has_velocity:
        y = np.column_stack([rep["east"], rep["v_east"], rep["north"], rep["v_north"]])
        idx = np.array([0, 1, 3, 4])
    else:
        y = np.column_stack([rep["east"], rep["north"]])
        idx = np.array([0, 3])
    return y, idx


def _plane_parts(plane, estimate: TrackEstimate, cfg: SmootherConfig):
    if plane == "horizontal":
        pm, x, P, mu = cfg.estimator.horizontal, estimate.x_h, estimate.P_h, estimate.mu_h
    elif plane == "vertical":
        pm, x, P, mu = cfg.estimator.vertical, estimate.x_v, estimate.P_v, estimate.mu_v
    else:
        raise ValueError(f"plane must be 'horizontal' or 'vertical', got {plane!r}")
    if P is None:
        raise ValueError("the estimate has no covariances: run the estimator with store_covariances=True")
    return pm, x, P, mu


def _window_measurements(plane, rep, win: _Window, cfg: SmootherConfig):
    """Measurement factors of a window (state indices 0..L) — the same model for every τ."""
    meas = []
    rows = win.rows
    dts = np.diff(win.t)
    if plane == "horizontal":
        hm = cfg.estimator.h_meas
        y, idx = _h_meas_arrays(rep, cfg)
        yprev = y[rows[0]]
        for j in range(1, len(rows)):
            yj = y[rows[j]]
            M, N, R = (np.asarray(v, float) for v in hm.noise(dts[j - 1]))
            if cfg.velocity_white_var is not None and hm.has_velocity:
                R = R.copy()
                R[[1, 3]] = cfg.velocity_white_var
            ok = np.isfinite(yj) & np.isfinite(yprev)
            if ok.any():
                c = np.flatnonzero(ok)
                H = np.zeros((len(c), 6))
                H[np.arange(len(c)), idx[c]] = 1.0
                Mc = M[c]
                Re = N[c] + R[c] + Mc * Mc * R[c]  # Var e(k) = N + R + M R Mᵀ
                ystar = yj[c] - Mc * yprev[c]  # y*(k) = y(k) − M y(k−1)
                if np.any(Mc != 0):
                    meas.append(ChainMeasurement(j, H, ystar, Re, -Mc[:, None] * H))
                else:
                    meas.append(ChainMeasurement(j, H, ystar, Re))
            yprev = yj  # the filter's y_prev: the previous accepted report (NaN included)
    else:
        vm = cfg.estimator.v_meas
        var = vm.white_var_m2 + vm.quantum_m ** 2 / 12.0  # R_v + Δ²/12
        z = rep["alt"]
        for j in range(1, len(rows)):
            zj = z[rows[j]]
            if np.isfinite(zj):
                meas.append(ChainMeasurement(j, np.array([[1.0, 0.0]]), np.array([zj]), np.array([var])))
    return meas


def _mode_log_prior(log_Pi, old, new, jtau):
    """log p(one-switch mode sequence) under Π(dt) (eq. 3.18): steps 1..jτ old, jτ+1..L new, and the
    mode before the window old. ``log_Pi`` (L, r, r) = log Π(dt_j)."""
    L = log_Pi.shape[0]
    m = np.where(np.arange(1, L + 1) <= jtau, old, new)
    prev = np.concatenate([[old], m[:-1]])
    return float(np.sum(log_Pi[np.arange(L), prev, m]))


def window_chain(track, estimate: TrackEstimate, plane: str, t_start: float, t_end: float, modes,
                 config: SmootherConfig | None = None):
    """The smoother's linear-Gaussian chain of a window for a given mode sequence.

    Parameters
    ----------
    track, estimate
        As for :func:`smooth_mcp`.
    plane : {"horizontal", "vertical"}
    t_start, t_end : float, s
        The window: accepted reports with t_start ≤ t ≤ t_end (no re-initialisation after the first).
    modes : int or (L,) int
        Mode of every step (one mode for all steps, or per step j = 1..L).
    config : SmootherConfig, optional

    Returns
    -------
    chain : LinearChain
        Prior = the IMM estimate at the first report; A, Q + ε I of the modes; the measurement
        factors of the module docstring; reference trajectory = the IMM estimates.
    t : (L+1,) s
        The window's report times.
    """
    cfg = config if config is not None else SmootherConfig()
    rep = report_arrays(track, estimate)
    acc, ta, is_init = _accepted(estimate)
    pm, xs, Ps, _ = _plane_parts(plane, estimate, cfg)
    win = _fixed_window(acc, ta, is_init, t_start, t_end)
    L = len(win.rows) - 1
    modes = np.broadcast_to(np.asarray(modes, int), (L,))
    if np.any((modes < 0) | (modes >= pm.r)):
        raise ValueError(f"modes must be in 0..{pm.r - 1}")
    A_all, Q_all = pm.transition(np.diff(win.t))
    Q_all = Q_all + cfg.regularization * np.eye(pm.n)
    P0 = Ps[win.rows[0]]
    chain = LinearChain(xs[win.rows[0]], 0.5 * (P0 + P0.T), A_all[np.arange(L), modes], Q_all[np.arange(L), modes],
                        _window_measurements(plane, rep, win, cfg), xs[win.rows])
    return chain, win.t.copy()


def _fixed_window(acc, ta, is_init, t_start, t_end) -> _Window:
    sel = np.flatnonzero((ta >= t_start - 1e-9) & (ta <= t_end + 1e-9))
    if len(sel) < 2:
        raise ValueError("the window needs at least two accepted reports")
    if np.any(is_init[sel[1:]]):
        raise ValueError("the estimator re-initialised inside the window")
    return _Window(acc[sel], ta[sel], 0, len(sel) - 1)


@dataclass
class SmoothedMCP:
    """A smoothed mode change point and its diagnostics.

    Attributes
    ----------
    mcp : ModeChangePoint
        The smoothed MCP (same type and fields as the filtered one; ``t_change`` refined, ``state``
        and ``covariance`` the smoothed estimate at it).
    filtered : ModeChangePoint
        The CUSUM's MCP it came from.
    smoothed : bool
        False when the window was too short (then ``mcp`` is ``filtered``).
    t_window : (2,) s
        First and last report time of the window.
    n_steps : int
        Steps L of the window.
    t_candidates : (C,) s; log_evidence : (C,); posterior : (C,)
        Candidate change times, log p(y | τ) + log p(τ) and the normalised posterior over them.
    window_t : (L+1,) s; window_x : (L+1, n)
        The smoothed trajectory over the window at the chosen τ (MAP τ for ``"mean"`` as well).
    cost_s : float
        Wall time of the smoothing.
    """

    mcp: ModeChangePoint
    filtered: ModeChangePoint
    smoothed: bool
    t_window: np.ndarray
    n_steps: int
    t_candidates: np.ndarray
    log_evidence: np.ndarray
    posterior: np.ndarray
    window_t: np.ndarray
    window_x: np.ndarray
    cost_s: float


def _old_mode(mcp: ModeChangePoint) -> int:
    return 1 - int(mcp.new_mode)


def smooth_mcp(track, estimate: TrackEstimate, mcp: ModeChangePoint, config: SmootherConfig | None = None, *,
               t_lo: float = -np.inf, t_hi: float = np.inf, _cache=None) -> SmoothedMCP:
    """Smooth one MCP with a GTSAM factor graph over its window and refine its change time.

    Parameters
    ----------
    track : hier_intent.io.Track, DataFrame, mapping, or the dict of :func:`report_arrays`
        The flight's reports (the rows the estimate was computed from).
    estimate : TrackEstimate
        The estimator's output for the flight (with covariances).
    mcp : ModeChangePoint
        One of ``estimate.mcps``.
    config : SmootherConfig, optional
    t_lo : float, s
        The window does not reach before this time (the previous MCP's change time in the plane).
    t_hi : float, s
        Upper bound of the window end when ``lead_s`` > 0 (the next MCP's change time).

    Returns
    -------
    SmoothedMCP

    Raises
    ------
    ValueError
        If the MCP's times are not accepted report times of the estimate, or the estimate has no
        covariances.
    """
    t0 = time.perf_counter()
    cfg = config if config is not None else SmootherConfig()
    rep = report_arrays(track, estimate)
    acc, ta, is_init = _cache if _cache is not None else _accepted(estimate)
    pm, xs, Ps, mus = _plane_parts(mcp.plane, estimate, cfg)
    win = _plan_window(acc, ta, is_init, mcp, t_lo, t_hi, cfg)
    L = len(win.rows) - 1
    if L < cfg.min_window_steps:
        return SmoothedMCP(mcp, mcp, False, np.array([win.t[0], win.t[-1]]), L, np.array([mcp.t_change]),
                           np.zeros(1), np.ones(1), win.t.copy(), xs[win.rows].copy(), time.perf_counter() - t0)
    old, new = _old_mode(mcp), int(mcp.new_mode)
    dts = np.diff(win.t)
    n = pm.n
    eps = cfg.regularization * np.eye(n)
    A_all, Q_all = pm.transition(dts)  # (L, r, n, n)
    Q_all = Q_all + eps
    meas = _window_measurements(mcp.plane, rep, win, cfg)
    with np.errstate(divide="ignore"):
        log_Pi = np.log(pm.chain.power(dts))  # (L, r, r); a zero entry makes its candidate impossible
    x_ref = xs[win.rows]
    m0, P0 = xs[win.rows[0]], Ps[win.rows[0]]
    P0 = 0.5 * (P0 + P0.T)
    refine = cfg.refine_change_time and mcp.plane in cfg.refine_planes
    cand = _change_candidates(mcp, win, cfg) if refine else np.array([win.j_change])
    if refine and (cfg.vertical_method if mcp.plane == "vertical" else cfg.horizontal_method) == "rate":
        return _smooth_rate(mcp, cfg, win, cand, old, new, A_all, Q_all, meas, m0, P0, x_ref, t0)

    def chain_at(jt):  # the window's chain with the mode switching after state jt
        modes = np.where(np.arange(1, L + 1) <= jt, old, new)
        return LinearChain(m0, P0, A_all[np.arange(L), modes], Q_all[np.arange(L), modes], meas, x_ref)

    sols, logev = [], []
    for jt in cand:
        need = (int(jt),) if (cfg.estimate == "mean" or len(cand) == 1) else ()
        s = solve_chain(chain_at(jt), marginal_at=need)
        sols.append(s)
        logev.append(s.log_evidence + _mode_log_prior(log_Pi, old, new, int(jt)))
    logev = np.array(logev)
    post = np.exp(logev - logev.max())
    post /= post.sum()
    ib = int(np.argmax(logev))
    sb = sols[ib]
    if cfg.estimate == "map" or len(cand) == 1:
        jb = int(cand[ib])
        if jb not in sb.cov:
            sb = solve_chain(chain_at(jb), marginal_at=(jb,))
        state, cov, t_change = sb.x[jb], sb.cov[jb], float(win.t[jb])
    else:
        state, cov, t_change = _candidate_mixture(sols, cand, post, win.t)
    out = ModeChangePoint(flight_id=mcp.flight_id, plane=mcp.plane, kind=mcp_kind(mcp.plane, old, new),
                          new_mode=new, t_change=t_change, t_detect=mcp.t_detect, state=np.array(state),
                          covariance=np.array(cov))
    return SmoothedMCP(out, mcp, True, np.array([win.t[0], win.t[-1]]), L, win.t[cand].copy(), logev, post,
                       win.t.copy(), sb.x.copy(), time.perf_counter() - t0)


def _change_candidates(mcp: ModeChangePoint, win, cfg: SmootherConfig) -> np.ndarray:
    """Window indices j of the candidate change times: ``win.t[j]`` within [k_c − ``search_before_s``,
    k_c + ``search_after_s``], not the last state, and always the detected k_c (``win.j_change``)."""
    L = len(win.rows) - 1
    lo, hi = mcp.t_change - cfg.search_before_s, mcp.t_change + cfg.search_after_s
    cand = np.flatnonzero((win.t >= lo - 1e-9) & (win.t <= hi + 1e-9) & (np.arange(L + 1) <= L - 1))
    if win.j_change not in cand:
        cand = np.union1d(cand, [win.j_change])
    return cand


def _candidate_mixture(sols, cand, post, t):
    """``estimate="mean"``: the posterior mixture over the candidate change times (those with a
    posterior above 1e-9 of the largest) of the smoothed state at the change — mean, covariance
    (within + between) and change time."""
    keep = post > 1e-9 * post.max()
    w = post[keep] / post[keep].sum()
    xsel = np.array([s.x[j] for s, j, k in zip(sols, cand, keep) if k])
    csel = np.array([s.cov[int(j)] for s, j, k in zip(sols, cand, keep) if k])
    state = w @ xsel
    d = xsel - state
    cov = np.einsum("c,cij->ij", w, csel) + np.einsum("c,ci,cj->ij", w, d, d)
    return state, 0.5 * (cov + cov.T), float(w @ t[cand[keep]])


def log_new_side(m, s, new, thr=CD_VERTICAL_SPEED_THRESHOLD):
    """log P(new mode's side of the threshold) and log P(old side) of a rate ~ N(m, s²).

    Mode 1 (CT, CD) when |rate| > ``thr`` (:func:`hier_intent.model.mode_from_rates`: 200 ft/min
    vertically, 1.5 °/s horizontally), mode 0 (CV, CH) otherwise. Computed with ``log_ndtr`` so
    that both stay finite far in the tails.

    Parameters
    ----------
    m, s : array
        Mean and s.d. of the smoothed rate (m/s or rad/s).
    new : int
        The new mode (1: CT/CD, 0: CV/CH).
    thr : float
        The threshold on |rate| (default 200 ft/min, m/s).

    Returns
    -------
    l_new, l_old : array
        log P(the new mode's side), log P(the old mode's side).
    """
    from scipy.special import log_ndtr

    am = np.abs(m)  # the band is symmetric: P(|ż| ≤ thr) is the same for ±m
    lo, up = log_ndtr((-thr - am) / s), log_ndtr((thr - am) / s)
    l_cd = np.logaddexp(lo, log_ndtr((am - thr) / s))   # log[P(ż < −thr) + P(ż > thr)]
    l_ch = up + np.log1p(-np.exp(lo - up))             # log[Φ((thr − |m|)/s) − Φ((−thr − |m|)/s)], lo < up
    return (l_cd, l_ch) if new == 1 else (l_ch, l_cd)


def _best_q(build, qs, L):
    """Solve the rate graph for every q (``build(q)`` → LinearChain); the solution of largest
    log-evidence p(y | q) (empirical Bayes), with marginals at states 1..L."""
    best = None
    for q in qs:
        sol = solve_chain(build(q), marginal_at=range(1, L + 1))
        if best is None or sol.log_evidence > best.log_evidence:
            best = sol
    return best


def _vertical_rate(cfg, win, meas, m0, P0, x_ref):
    """Smoothed ż_j ~ N(m_j, s_j²), j = 1..L, of the window (rate model of ``rate_model``)."""
    L = len(win.rows) - 1
    dts = np.diff(win.t)
    qs = tuple(np.atleast_1d(np.asarray(cfg.rate_q, float)))
    if cfg.rate_model == "jerk":  # [z, ż, z̈], white jerk (Wiener vertical acceleration)
        A3 = np.zeros((L, 3, 3))
        A3[:, 0, 0] = A3[:, 1, 1] = A3[:, 2, 2] = 1.0
        A3[:, 0, 1] = A3[:, 1, 2] = dts
        A3[:, 0, 2] = 0.5 * dts ** 2
        Bv = np.stack([0.5 * dts ** 2, dts, np.ones(L)], -1)
        m3 = np.concatenate([m0, [0.0]])
        P3 = np.zeros((3, 3))
        P3[:2, :2] = P0
        P3[2, 2] = cfg.rate_acc_sd ** 2
        xr3 = np.column_stack([x_ref, np.zeros(L + 1)])
        meas3 = [ChainMeasurement(mz_.j, np.array([[1.0, 0.0, 0.0]]), mz_.y, mz_.R) for mz_ in meas]

        def build(q):
            Q3 = q * Bv[:, :, None] * Bv[:, None, :] + cfg.regularization * np.eye(3)
            return LinearChain(m3, P3, A3, Q3, meas3, xr3)
    else:  # the IMM's CD model
        def build(q):
            A_cd, Qf = MotionModel("cd", q).matrices_factor(dts)
            return LinearChain(m0, P0, A_cd, Qf @ np.swapaxes(Qf, -1, -2) + cfg.regularization * np.eye(2), meas,
                               x_ref)
    rate = _best_q(build, qs, L)
    return rate.x[1:, 1], np.sqrt(np.array([rate.cov[j][1, 1] for j in range(1, L + 1)]))


def _turn_rate(cfg, win, meas, m0, P0, x_ref):
    """Smoothed turn rate ψ̇_j = (ξ̇ η̈ − η̇ ξ̈)/V² ~ N(m_j, s_j²), j = 1..L (linearised about the
    smoothed mean), from the IMM's CT model (Wiener acceleration) on every step, q of ``turn_rate_q``."""
    L = len(win.rows) - 1
    dts = np.diff(win.t)
    qs = tuple(np.atleast_1d(np.asarray(cfg.turn_rate_q, float)))

    def build(q):
        A, Qf = MotionModel("ct", q).matrices_factor(dts)
        return LinearChain(m0, P0, A, Qf @ np.swapaxes(Qf, -1, -2) + cfg.regularization * np.eye(6), meas, x_ref)

    sol = _best_q(build, qs, L)
    x = sol.x[1:]
    vx, ax, vy, ay = x[:, 1], x[:, 2], x[:, 4], x[:, 5]
    V2 = np.maximum(vx * vx + vy * vy, 1.0)  # 1 m/s: a guard for a hovering estimate only
    w = (vx * ay - vy * ax) / V2
    G = np.zeros((L, 6))  # ∂ψ̇/∂x
    G[:, 1] = ay / V2 - 2.0 * vx * w / V2
    G[:, 2] = -vy / V2
    G[:, 4] = -ax / V2 - 2.0 * vy * w / V2
    G[:, 5] = vx / V2
    C = np.array([sol.cov[j] for j in range(1, L + 1)])
    return w, np.sqrt(np.einsum("li,lij,lj->l", G, C, G))


def _smooth_rate(mcp, cfg, win, cand, old, new, A_all, Q_all, meas, m0, P0, x_ref, t0):
    """Change time from the smoothed rate and the mode's threshold definition (``*_method="rate"``).

    Vertically ADS-B has no vertical velocity (``hier_intent.measurement``): the quantized altitude
    is all there is. A graph over the window with one rate model on every step — vertically
    [z, ż, z̈] with white jerk (``rate_model="jerk"``) or the IMM's CD, horizontally the IMM's CT —
    and the same measurement factors gives smoothed marginals of the rate r_j ~ N(m_j, s_j²)
    (GTSAM ``Marginals``; the turn rate linearised); with several q the one of largest log-evidence
    is used. The modes are *defined* by |ż| > 200 ft/min and |ψ̇| > 1.5 °/s
    (:func:`hier_intent.model.mode_from_rates`), so each candidate τ (the last old-mode state) is
    scored by the log-probability of the one-switch segmentation of the window,

        S(τ) = Σ_{j ≤ τ} log P(r_j on the old side) + Σ_{τ < j ≤ L} log P(r_j on the new side),

    and the MAP τ (or the mean over exp S, ``estimate="mean"``) is taken. The MCP state at τ is the
    smoothed state of the IMM-mode graph (old mode on the steps up to τ, new after).
    """
    L = len(win.rows) - 1
    if mcp.plane == "vertical":
        mz, sz = _vertical_rate(cfg, win, meas, m0, P0, x_ref)
        thr = CD_VERTICAL_SPEED_THRESHOLD
    else:
        mz, sz = _turn_rate(cfg, win, meas, m0, P0, x_ref)
        thr = CT_TURN_RATE_THRESHOLD
    l_new, l_old = log_new_side(mz, sz, new, thr)
    c_old = np.concatenate([[0.0], np.cumsum(l_old)])        # Σ_{j≤τ} log P(old side), τ = 0..L
    c_new = np.concatenate([[0.0], np.cumsum(l_new)])
    score = c_old[cand] + (c_new[L] - c_new[cand])
    post = np.exp(score - score.max())
    post /= post.sum()
    jb = int(cand[int(np.argmax(score))])

    def at(jt):
        modes = np.where(np.arange(1, L + 1) <= jt, old, new)
        return solve_chain(LinearChain(m0, P0, A_all[np.arange(L), modes], Q_all[np.arange(L), modes], meas, x_ref),
                           marginal_at=(int(jt),))

    sb = at(jb)
    if cfg.estimate == "map" or len(cand) == 1:
        state, cov, t_change = sb.x[jb], sb.cov[jb], float(win.t[jb])
    else:
        keep = post > 1e-9 * post.max()
        w = post[keep] / post[keep].sum()
        ss = [sb if int(j) == jb else at(int(j)) for j in cand[keep]]
        xsel = np.array([s_.x[int(j)] for s_, j in zip(ss, cand[keep])])
        csel = np.array([s_.cov[int(j)] for s_, j in zip(ss, cand[keep])])
        state = w @ xsel
        d = xsel - state
        cov = np.einsum("c,cij->ij", w, csel) + np.einsum("c,ci,cj->ij", w, d, d)
        cov = 0.5 * (cov + cov.T)
        t_change = float(w @ win.t[cand[keep]])
    out = ModeChangePoint(flight_id=mcp.flight_id, plane=mcp.plane, kind=mcp_kind(mcp.plane, old, new),
                          new_mode=new, t_change=t_change, t_detect=mcp.t_detect, state=np.array(state),
                          covariance=np.array(cov))
    return SmoothedMCP(out, mcp, True, np.array([win.t[0], win.t[-1]]), L, win.t[cand].copy(), score, post,
                       win.t.copy(), sb.x.copy(), time.perf_counter() - t0)


def smooth_track_mcps(track, estimate: TrackEstimate, config: SmootherConfig | None = None) -> list:
    """Smooth every MCP of one flight (both planes); list of :class:`SmoothedMCP` in the order of
    ``estimate.mcps``.

    Within a plane the MCPs are processed in time order; each window starts no earlier than the
    previous MCP's *refined* change time and (with ``lead_s`` > 0) ends before the next one's.
    """
    cfg = config if config is not None else SmootherConfig()
    rep = report_arrays(track, estimate)
    cache = _accepted(estimate)
    out = [None] * len(estimate.mcps)
    for plane in ("horizontal", "vertical"):
        idx = [i for i, m in enumerate(estimate.mcps) if m.plane == plane]
        idx.sort(key=lambda i: (estimate.mcps[i].t_change, estimate.mcps[i].t_detect))
        t_lo = -np.inf
        for a, i in enumerate(idx):
            m = estimate.mcps[i]
            t_hi = estimate.mcps[idx[a + 1]].t_change if a + 1 < len(idx) else np.inf
            s = smooth_mcp(rep, estimate, m, cfg, t_lo=t_lo, t_hi=t_hi, _cache=cache)
            out[i] = s
            t_lo = s.mcp.t_change
    return out


def smooth_mcps(track, track_estimate: TrackEstimate, config: SmootherConfig | None = None) -> list:
    """The flight's MCPs with smoothed states and refined change times (list of ModeChangePoint,
    in the order of ``track_estimate.mcps``). See :func:`smooth_track_mcps`."""
    return [s.mcp for s in smooth_track_mcps(track, track_estimate, config)]


def mcps_for(source, track, track_estimate: TrackEstimate, config: SmootherConfig | None = None) -> list:
    """MCPs of one flight from the chosen :class:`MCPSource` (``"filtered"`` or ``"smoothed"``)."""
    src = MCPSource(source)
    if src is MCPSource.FILTERED:
        return list(track_estimate.mcps)
    return smooth_mcps(track, track_estimate, config)


# ====================================================================== exact hybrid check
@dataclass
class HybridCheck:
    """Mode sequences of one window: GTSAM hybrid MAP vs the IMM's.

    Step j (j = 1..L) is the interval (t_{j−1}, t_j]; its mode drives x_{j−1} → x_j.

    Attributes
    ----------
    t : (L+1,) s
        Window report times.
    hybrid : (L,) int
        MAP mode sequence of p(M | y) (GTSAM hybrid elimination).
    hybrid_marginal : (L,) float or None
        p(M_j = 1 | y) when computed (exact runs).
    argmax : (L,) int
        IMM argmax μ at t_j (eq. 3.71).
    cusum : (L,) int
        The CUSUM segmentation: the plane's mode between MCP change times (old up to and including
        the step ending at k_c, new after).
    pruned : bool
        True when the hybrid elimination was pruned to ``max_leaves`` hypotheses.
    cost_s : float
    """

    t: np.ndarray
    hybrid: np.ndarray
    hybrid_marginal: np.ndarray | None
    argmax: np.ndarray
    cusum: np.ndarray
    pruned: bool
    cost_s: float


def hybrid_chain_map(m0, P0, A_modes, Q_modes, meas, Pi_steps, p_first, x_ref=None, max_leaves=None,
                     exact_steps: int = 12, marginals: bool = False):
    """MAP mode sequence of a switching linear-Gaussian chain by GTSAM hybrid elimination.

    Parameters
    ----------
    m0 : (n,); P0 : (n, n)
        Prior of x_0.
    A_modes, Q_modes : (L, r, n, n)
        Per step and mode transition and (SPD) process noise.
    meas : list of ChainMeasurement
    Pi_steps : (L, r, r)
        Mode chain over each step, ``Pi[j, i, k] = p(M_j = k | M_{j−1} = i)`` (the first is unused).
    p_first : (r,)
        Prior of the first step's mode M_1.
    x_ref : (L+1, n), optional
        Reference trajectory (variables are corrections to it).
    max_leaves : int or None
        Hypotheses kept by incremental pruning (``HybridGaussianISAM``); None with L ≤ ``exact_steps``:
        one batch elimination without pruning (exact).
    marginals : bool
        Also return p(M_j | y) (exact runs only).

    Returns
    -------
    modes : (L,) int; marginal : (L, r) or None; pruned : bool
    """
    import gtsam

    L, r, n = A_modes.shape[0], A_modes.shape[1], A_modes.shape[2]
    xr = np.zeros((L + 1, n)) if x_ref is None else np.asarray(x_ref, float)
    X = [gtsam.symbol("x", j) for j in range(L + 1)]
    Mk = [gtsam.symbol("m", j) for j in range(L + 1)]  # Mk[j]: mode of step j (j ≥ 1)

    def spec(P):
        return " ".join("/".join(repr(float(v)) for v in row) for row in P)

    def step_graph(j):
        g = gtsam.HybridGaussianFactorGraph()
        if j == 1:
            Lpi = np.linalg.inv(_chol_info(P0, "prior covariance P0"))
            g.push_back(gtsam.JacobianFactor(X[0], Lpi, Lpi @ (m0 - xr[0]), gtsam.noiseModel.Unit.Create(n)))
            g.push_back(gtsam.DiscreteConditional((Mk[1], r), "/".join(repr(float(v)) for v in p_first)))
        else:
            g.push_back(gtsam.DiscreteConditional((Mk[j], r), [(Mk[j - 1], r)], spec(Pi_steps[j - 1])))
        conds = []
        for m in range(r):
            A, Q = A_modes[j - 1, m], Q_modes[j - 1, m]
            Li = np.linalg.inv(_chol_info(Q, f"Q of step {j}, mode {m}"))
            d = Li @ (A @ xr[j - 1] - xr[j])  # L⁻¹(δ_j − A δ_{j−1}) = L⁻¹(A x̄_{j−1} − x̄_j) + unit noise
            conds.append(gtsam.GaussianConditional(X[j], d, Li, X[j - 1], -Li @ A, gtsam.noiseModel.Unit.Create(n)))
        g.push_back(gtsam.HybridGaussianConditional((Mk[j], r), conds))
        for mz in by_j.get(j, []):
            f, _ = _meas_factor(gtsam, X, xr, mz)
            g.push_back(f)
        return g

    by_j = {}
    for mz in meas:
        by_j.setdefault(int(mz.j), []).append(mz)
    exact = max_leaves is None
    if exact and L > exact_steps:
        raise ValueError(f"an unpruned hybrid elimination of {L} steps has {r}^{L} hypotheses; pass max_leaves")
    if exact:
        return _hybrid_exact([step_graph(j) for j in range(1, L + 1)], X, Mk[1:], r, marginals)
    isam = gtsam.HybridGaussianISAM()
    for j in range(1, L + 1):
        isam.update(step_graph(j), int(max_leaves))
    hv = isam.optimize()
    modes = np.array([hv.atDiscrete(k) for k in Mk[1:]], int)
    return modes, None, True


def _cusum_segmentation(estimate: TrackEstimate, plane, rows_t):
    """Mode of the step starting at each time in ``rows_t``: the CUSUM's, from its MCPs' change times."""
    ms = sorted((m for m in estimate.mcps if m.plane == plane), key=lambda m: m.t_change)
    if ms:
        m0 = _old_mode(ms[0])
    else:
        mode = estimate.mode_h if plane == "horizontal" else estimate.mode_v
        m0 = int(mode[0])
    seg = np.full(len(rows_t), m0, int)
    for m in ms:
        seg[rows_t >= m.t_change - 1e-9] = int(m.new_mode)
    return seg


def _hybrid_exact(graphs, X, modes_keys, r: int, marginals: bool):
    """:func:`hybrid_chain_map` without pruning: one batch elimination (continuous variables first)
    of the step graphs; (modes, p(M_j | y) or None, False)."""
    import gtsam

    hfg = gtsam.HybridGaussianFactorGraph()
    for g in graphs:
        hfg.push_back(g)
    order = gtsam.Ordering()
    for k in list(X) + list(modes_keys):
        order.push_back(k)
    hbn = hfg.eliminateSequential(order)
    hv = hbn.optimize()
    modes = np.array([hv.atDiscrete(k) for k in modes_keys], int)
    return modes, (_discrete_marginals(hbn, modes_keys, r) if marginals else None), False


def _discrete_marginals(hbn, modes_keys, r: int) -> np.ndarray:
    """(L, r) p(M_j | y) of an eliminated hybrid Bayes net, by enumerating its discrete posterior
    over the r^L mode sequences (L ≤ ``exact_steps``)."""
    import gtsam

    L = len(modes_keys)
    dbn = hbn.discreteMarginal()
    seqs = np.array(list(np.ndindex(*([r] * L))), int)
    p = np.empty(len(seqs))
    for i, sq in enumerate(seqs):
        dv = gtsam.DiscreteValues()
        for k, v in zip(modes_keys, sq):
            dv[k] = int(v)
        p[i] = dbn.evaluate(dv)
    p /= p.sum()
    return np.stack([np.bincount(seqs[:, j], weights=p, minlength=r) for j in range(L)])


def hybrid_mode_check(track, estimate: TrackEstimate, plane: str, t_start: float, t_end: float,
                      config: SmootherConfig | None = None, max_leaves: int | None = 64,
                      exact_steps: int = 12, marginals: bool = False) -> HybridCheck:
    """Exact (or pruned) hybrid MAP modes of a window, against the IMM argmax and CUSUM modes.

    The window is the accepted reports with t_start ≤ t ≤ t_end (no re-initialisation inside);
    the same factors as :func:`smooth_mcp` (prior = IMM estimate at the first report; motion factors
    of both modes with Q + ε I; differenced ADS-B or altitude factors), a discrete mode per step
    with Π(dt) and, for the first step, the IMM's μ at the first report propagated by Π.

    Parameters
    ----------
    max_leaves : int or None
        None: exact (needs L ≤ ``exact_steps``); otherwise incremental with pruning.

    Returns
    -------
    HybridCheck
    """
    t0 = time.perf_counter()
    cfg = config if config is not None else SmootherConfig()
    rep = report_arrays(track, estimate)
    acc, ta, is_init = _accepted(estimate)
    pm, xs, Ps, mus = _plane_parts(plane, estimate, cfg)
    win = _fixed_window(acc, ta, is_init, t_start, t_end)
    L = len(win.rows) - 1
    dts = np.diff(win.t)
    A_all, Q_all = pm.transition(dts)
    Q_all = Q_all + cfg.regularization * np.eye(pm.n)
    meas = _window_measurements(plane, rep, win, cfg)
    Pi_steps = pm.chain.power(dts)
    mu0 = np.asarray(mus[win.rows[0]], float)
    p_first = mu0 @ Pi_steps[0]
    P0 = Ps[win.rows[0]]
    modes, marg, pruned = hybrid_chain_map(xs[win.rows[0]], 0.5 * (P0 + P0.T), A_all, Q_all, meas, Pi_steps,
                                           p_first, xs[win.rows], max_leaves, exact_steps, marginals)
    mu = mus[win.rows[1:]]
    argmax = (mu[:, 1] > mu[:, 0]).astype(int)
    cusum = _cusum_segmentation(estimate, plane, win.t[:-1])
    return HybridCheck(win.t.copy(), modes, None if marg is None else marg[:, 1], argmax, cusum, pruned,
                       time.perf_counter() - t0)


def mcp_position_3d(mcp: ModeChangePoint, estimate: TrackEstimate) -> np.ndarray:
    """ENU position (3,) of an MCP: its plane's coordinates from ``mcp.state``, the other plane's
    from the estimate's filtered state at ``mcp.t_change`` (linear interpolation over the accepted
    reports) — as :mod:`hier_intent.inference.extraction` builds the navigation-state observations."""
    acc, ta, _ = _accepted(estimate)
    if mcp.plane == "horizontal":
        z = np.interp(mcp.t_change, ta, estimate.x_v[acc, 0])
        return np.array([mcp.state[0], mcp.state[3], z])
    if mcp.plane == "vertical":
        e = np.interp(mcp.t_change, ta, estimate.x_h[acc, 0])
        n = np.interp(mcp.t_change, ta, estimate.x_h[acc, 3])
        return np.array([e, n, mcp.state[0]])
    raise ValueError(f"plane must be 'horizontal' or 'vertical', got {mcp.plane!r}")


def _other_plane_at(estimate: TrackEstimate, t: float, plane: str):
    """Filtered state and covariance of the *other* plane at time t (interpolated over accepted reports)."""
    acc, ta, _ = _accepted(estimate)
    x, P = (estimate.x_v, estimate.P_v) if plane == "horizontal" else (estimate.x_h, estimate.P_h)
    xi = np.array([np.interp(t, ta, x[acc, c]) for c in range(x.shape[1])])
    Pd = None if P is None else np.array([np.interp(t, ta, P[acc, c, c]) for c in range(x.shape[1])])
    return xi, Pd


def _table_values(m: ModeChangePoint, est: TrackEstimate) -> list:
    """A smoothed MCP's values of the MCP-table columns ``t_change``, ``east_m`` … ``v_up_mps``,
    ``sd_h_m``, ``sd_v_m``: its plane from the smoothed state, the other plane's estimate at k_c."""
    pos = mcp_position_3d(m, est)
    xo, Po = _other_plane_at(est, m.t_change, m.plane)
    if m.plane == "horizontal":
        v = (m.state[1], m.state[4], xo[1])
        sd_h = np.sqrt(0.5 * (m.covariance[0, 0] + m.covariance[3, 3]))
        sd_v = np.sqrt(Po[0])
    else:
        v = (xo[1], xo[4], m.state[1])
        sd_h = np.sqrt(0.5 * (Po[0] + Po[3]))
        sd_v = np.sqrt(m.covariance[0, 0])
    return [m.t_change, *pos, *v, sd_h, sd_v]


def smoothed_mcp_table(table, data, config: SmootherConfig | None = None):
    """The MCP table of :func:`hier_intent.inference.extraction.extract_mcps` with every TCP row smoothed.

    The switch for learning (:class:`MCPSource`): ``NavigationModelLearner.fit`` accepts an
    ``MCPTable``, so ``fit(smoothed_mcp_table(extract_mcps(data, airport, config=c), data,
    SmootherConfig(estimator=c)))`` learns from smoothed MCPs, ``fit(extract_mcps(...))`` from the
    filtered ones (thesis). Each flight is re-estimated with ``config.estimator`` (which must be the
    extraction's configuration), its MCPs smoothed (:func:`smooth_track_mcps`), and every TCP row
    gets the smoothed ``t_change``, 3-D position (:func:`mcp_position_3d`), velocity and s.d.; goal
    events and the ``at_start`` flags are kept, rows re-sorted by change time within each flight.

    Parameters
    ----------
    table : MCPTable
    data : DataFrame (canonical reports) or list of hier_intent.io.Track
        The data the table was extracted from.
    config : SmootherConfig, optional

    Returns
    -------
    MCPTable

    Raises
    ------
    ValueError
        If a flight of the table is missing from ``data``, or a TCP row has no MCP of the same plane,
        kind and detection time in the re-estimate (another estimator configuration).
    """
    import pandas as pd

    from .estimation import estimate_track
    from .extraction import MCPTable

    cfg = config if config is not None else SmootherConfig()
    if hasattr(data, "groupby"):
        tracks = {str(f): g for f, g in data.groupby(data["flight_id"].astype(str), sort=False)}
    else:
        tracks = {str(tr.flight_id): tr for tr in data}
    frame = table.frame.copy()
    tcp_kinds = {"CV->CT", "CH->CD", "CD->CH"}
    cols = ["t_change", "east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps", "v_up_mps", "sd_h_m", "sd_v_m"]
    fid_col = frame["flight_id"].astype(str)
    for fid in pd.unique(fid_col[frame["kind"].isin(tcp_kinds)]):
        if fid not in tracks:
            raise ValueError(f"flight {fid} of the MCP table is not in the data")
        tr = tracks[fid]
        est = estimate_track(tr, config=cfg.estimator, flight_id=fid)
        look = {(s.mcp.plane, s.mcp.kind.value, round(float(s.mcp.t_detect), 6)): s.mcp
                for s in smooth_track_mcps(tr, est, cfg) if s.mcp.kind is not None}
        rows = np.flatnonzero((fid_col == fid).to_numpy() & frame["kind"].isin(tcp_kinds).to_numpy())
        for r in rows:
            key = (frame.at[frame.index[r], "plane"], frame.at[frame.index[r], "kind"],
                   round(float(frame.at[frame.index[r], "t_detect"]), 6))
            m = look.get(key)
            if m is None:
                raise ValueError(f"flight {fid}: no smoothed MCP for table row {key} (another estimator configuration?)")
            frame.loc[frame.index[r], cols] = _table_values(m, est)
    order = {"CV->CT": 0, "CH->CD": 1, "CD->CH": 2, "goal": 3}
    flights = {f: i for i, f in enumerate(table.flights["flight_id"].astype(str))}
    frame = frame.assign(_f=fid_col.map(flights), _k=frame["kind"].map(order))
    frame = frame.sort_values(["_f", "t_change", "_k", "goal"], kind="stable").drop(columns=["_f", "_k"])
    cfg_summary = dict(table.config)
    cfg_summary["mcp_source"] = MCPSource.SMOOTHED.value
    return MCPTable(frame.reset_index(drop=True), table.flights.copy(), table.airport, cfg_summary)
