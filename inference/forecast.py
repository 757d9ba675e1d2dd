"""Predictive distribution over future position: a Gaussian mixture per look-ahead (issue 19, ``docs/forecast.md``).

Each predicted path c of an aircraft carries, at look-ahead t_q, a Gaussian around its position
μ_cq whose covariance is diagonal in the path's own axes — along-track (the horizontal direction
of travel u_cq at that point), cross-track (v_cq, u turned 90° to the left) and vertical:

    Σ_cq = σ_a²(t_q) u uᵀ + σ_c²(t_q) v vᵀ + σ_z²(t_q) e_z e_zᵀ,

the three s.d. growing with look-ahead (learned from training residuals per path kind,
:class:`hier_intent.learning.forecast_errors.ForecastErrorLearner`). The path probabilities
w_c (thesis §5.4: the probability of each intent path, renormalised over the paths kept) make
the predictive density at t_q a mixture

    p(y_q) = Σ_c w_c N(y_q; μ_cq, Σ_cq).

:class:`ForecastMixture` holds it for N aircraft (or windows) with C paths padded; it gives the
log density (log space throughout), samples (explicit ``numpy.random.Generator``), the mass of
the highest-density region through a point (:meth:`ForecastMixture.hpd_mass`: the region of
coverage α contains y iff that mass ≤ α) and marginal quantiles per axis. Positions are ENU, m;
times s (``hier_intent.units``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

__all__ = ["AXES", "ForecastInputs", "ForecastMixture", "track_directions", "local_axes_residuals", "gaussian_log_density"]

#: The three error axes, in the order of every ``sigma`` array's last dimension.
AXES = ("along", "cross", "vertical")
_LOG_2PI = float(np.log(2.0 * np.pi))


def track_directions(means: np.ndarray) -> np.ndarray:
    """Unit horizontal direction of travel at every look-ahead point of each path.

    Parameters
    ----------
    means : (..., Q, 3) m
        Path positions at increasing look-ahead.

    Returns
    -------
    (..., Q, 2)
        (east, north) unit vector: the central difference of neighbouring points (one-sided at
        the ends, ``numpy.gradient``); where a path does not move horizontally (< 1 mm), the
        nearest moving point's direction, and east for a path that never moves.
    """
    m = np.asarray(means, float)[..., :2]
    if m.shape[-2] < 2:
        d = np.zeros(m.shape)
    else:
        d = np.gradient(m, axis=-2)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    moving = n[..., 0] > 1e-3
    u = np.where(moving[..., None], d / np.where(n > 0, n, 1.0), np.nan)
    # fill a stationary point from the nearest moving one along the look-ahead axis
    Q = u.shape[-2]
    idx = np.where(moving, np.arange(Q), -1)
    fwd = np.maximum.accumulate(idx, axis=-1)
    bwd = np.flip(np.minimum.accumulate(np.flip(np.where(moving, np.arange(Q), Q), -1), axis=-1), -1)
    src = np.where(fwd >= 0, fwd, np.minimum(bwd, Q - 1))
    u = np.take_along_axis(u, src[..., None].repeat(2, -1), axis=-2)
    return np.where(np.isfinite(u), u, np.array([1.0, 0.0]))


def local_axes_residuals(y: np.ndarray, means: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Residual y − μ in the path's (along, cross, vertical) axes: (..., 3) m.

    ``y`` and ``means`` (..., 3) broadcast together; ``directions`` (..., 2) unit (east, north) of
    travel (:func:`track_directions`); cross-track is positive to the left of travel.
    """
    r = np.asarray(y, float) - np.asarray(means, float)
    ue, un = directions[..., 0], directions[..., 1]
    a = r[..., 0] * ue + r[..., 1] * un
    c = -r[..., 0] * un + r[..., 1] * ue
    return np.stack([a, c, r[..., 2]], axis=-1)


def gaussian_log_density(resid: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """log N(r; 0, diag σ²) summed over the last axis (3 axes): (...,) from (..., 3) and (..., 3)."""
    s = np.asarray(sigma, float)
    z = np.asarray(resid, float) / s
    return -0.5 * (z ** 2).sum(-1) - np.log(s).sum(-1) - 1.5 * _LOG_2PI


@dataclass
class ForecastInputs:
    """The path model's side of a forecast: N windows (aircraft at one time) with C paths padded.

    Attributes
    ----------
    lookahead_s : (Q,) s
    means : (N, C, Q, 3) m
    weights : (N, C) path probabilities, each row summing to 1 (0 = padding)
    kind : (N, C) int, index into the learner's ``kinds`` (−1 = padding)
    """

    lookahead_s: np.ndarray
    means: np.ndarray
    weights: np.ndarray
    kind: np.ndarray

    def __len__(self) -> int:
        return int(self.means.shape[0])

    def subset(self, rows) -> "ForecastInputs":
        """The windows ``rows`` (index or mask)."""
        return ForecastInputs(self.lookahead_s, self.means[rows], self.weights[rows], self.kind[rows])


@dataclass
class ForecastMixture:
    """Gaussian-mixture predictive distribution of N aircraft at Q look-ahead times.

    Attributes
    ----------
    lookahead_s : (Q,) s
    means : (N, C, Q, 3) m
        Path positions μ_cq (padding rows: any finite value).
    weights : (N, C) or (N, C, Q)
        Path probabilities w_c ≥ 0 (or w_cq, one mixture per look-ahead), summing to 1 over each
        aircraft's paths (0 = padding); stored as (N, C, Q).
    sigma : (N, C, Q, 3) m
        Along-track, cross-track and vertical s.d. (:data:`AXES`), > 0.
    kind : (N, C) int, optional
        Path kind of each component (index into the learner's kinds; −1 = padding).
    """

    lookahead_s: np.ndarray
    means: np.ndarray
    weights: np.ndarray
    sigma: np.ndarray
    kind: np.ndarray | None = None

    def __post_init__(self):
        self.lookahead_s = np.asarray(self.lookahead_s, float)
        self.means = np.asarray(self.means, float)
        self.weights = np.asarray(self.weights, float)
        self.sigma = np.asarray(self.sigma, float)
        N, C, Q = self.means.shape[:3]
        if self.means.shape != (N, C, Q, 3) or self.sigma.shape != self.means.shape:
            raise ValueError(f"means and sigma must be (N, C, Q, 3), got {self.means.shape}, {self.sigma.shape}")
        if self.weights.shape == (N, C):
            self.weights = np.repeat(self.weights[:, :, None], Q, axis=2)
        if self.weights.shape != (N, C, Q) or self.lookahead_s.shape != (Q,):
            raise ValueError(f"weights must be ({N}, {C}) or ({N}, {C}, {Q}) and lookahead_s ({Q},), got "
                             f"{self.weights.shape}, {self.lookahead_s.shape}")
        if np.any(self.weights < 0) or not np.allclose(self.weights.sum(1), 1.0, atol=1e-9):
            raise ValueError("weights must be ≥ 0 and sum to 1 over each aircraft's paths")
        if np.any(~(np.moveaxis(self.sigma, 3, 0)[:, self.weights > 0] > 0)):
            raise ValueError("sigma must be > 0 for every path with positive weight")
        self.directions = track_directions(self.means)  # (N, C, Q, 2)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(N, C, Q)."""
        return self.means.shape[:3]

    def subset(self, rows) -> "ForecastMixture":
        """The mixture of the aircraft ``rows`` (index or mask over N)."""
        return ForecastMixture(self.lookahead_s, self.means[rows], self.weights[rows], self.sigma[rows],
                               None if self.kind is None else self.kind[rows])

    def component_log_density(self, y: np.ndarray) -> np.ndarray:
        """log w_c + log N(y_q; μ_cq, Σ_cq): (N, C, Q) from y (N, Q, 3); −inf for padding."""
        y = np.asarray(y, float)
        if y.shape != (self.shape[0], self.shape[2], 3):
            raise ValueError(f"y must be ({self.shape[0]}, {self.shape[2]}, 3), got {y.shape}")
        r = local_axes_residuals(y[:, None], self.means, self.directions)
        s = np.where(self.weights[..., None] > 0, self.sigma, 1.0)
        with np.errstate(divide="ignore"):
            lw = np.log(self.weights)
        return lw + gaussian_log_density(r, s)

    def log_density(self, y: np.ndarray) -> np.ndarray:
        """log p(y_q) of the mixture at each look-ahead: (N, Q) from y (N, Q, 3), natural log, m⁻³."""
        return logsumexp(self.component_log_density(y), axis=1)

    def log_density_many(self, ys: np.ndarray) -> np.ndarray:
        """log p at S points per aircraft and look-ahead: (N, S, Q) from ys (N, S, Q, 3)."""
        r = local_axes_residuals(ys[:, :, None], self.means[:, None], self.directions[:, None])  # (N, S, C, Q, 3)
        s = np.where(self.weights[..., None] > 0, self.sigma, 1.0)[:, None]
        with np.errstate(divide="ignore"):
            lw = np.log(self.weights)[:, None]
        return logsumexp(lw + gaussian_log_density(r, s), axis=2)

    def sample(self, rng: np.random.Generator, n: int, joint: bool = False) -> np.ndarray:
        """``n`` draws per aircraft: (N, n, Q, 3) m.

        ``joint=False``: every look-ahead drawn on its own from its mixture (marginals).
        ``joint=True``: one uniform u per draw picks the path at every look-ahead (the first c
        with cumulative weight Σ_{c'≤c} w_c'q ≥ u: one path per draw when the weights do not
        vary with look-ahead) and one standard-normal triple per draw is scaled by σ(t_q) at
        every look-ahead — the error grows coherently along the path (perfectly correlated over
        look-ahead; an assumption, used for events over a time span).
        """
        N, C, Q = self.shape
        u = rng.random((N, int(n), 1 if joint else Q))
        cw = np.cumsum(self.weights, 1)  # (N, C, Q)
        comp = (u[..., None] > np.moveaxis(cw, 1, 2)[:, None, :, :]).sum(-1)  # (N, n, Q)
        comp = np.minimum(comp, C - 1)
        z = rng.standard_normal((N, int(n), 1 if joint else Q, 3))
        ii, qq = np.arange(N)[:, None, None], np.arange(Q)[None, None, :]
        mu, sd, d = self.means[ii, comp, qq], self.sigma[ii, comp, qq], self.directions[ii, comp, qq]
        e = z * sd  # (N, n, Q, 3) in (along, cross, vertical)
        east = e[..., 0] * d[..., 0] - e[..., 1] * d[..., 1]
        north = e[..., 0] * d[..., 1] + e[..., 1] * d[..., 0]
        return mu + np.stack([east, north, e[..., 2]], axis=-1)

    def hpd_mass(self, y: np.ndarray, rng: np.random.Generator, n_samples: int = 256,
                 chunk: int = 512) -> np.ndarray:
        """Mass of the highest-density region whose boundary passes through y: (N, Q) in [0, 1].

        m(y) = P_{Y∼p}(p(Y) > p(y)), estimated with ``n_samples`` draws per aircraft and
        look-ahead (:meth:`sample`, marginal). The α-region {x: m(x) ≤ α} is the smallest region
        of probability α, so y lies in it iff m(y) ≤ α; for a calibrated forecast m(Y) is uniform
        on [0, 1] (the probability integral transform of the density).
        """
        y = np.asarray(y, float)
        out = np.empty(y.shape[:2])
        N, C, Q = self.shape
        step = max(1, int(chunk) // max(1, (int(n_samples) * C * Q) // 20000))  # bounded memory per chunk
        for c0 in range(0, N, step):
            sl = slice(c0, min(c0 + step, N))
            sub = self.subset(sl)
            ly = sub.log_density(y[sl])  # (n, Q)
            ls = sub.log_density_many(sub.sample(rng, n_samples))  # (n, S, Q)
            out[sl] = (ls > ly[:, None, :]).mean(1)
        return out

    def marginal_quantiles(self, levels, rng: np.random.Generator, n_samples: int = 2000) -> np.ndarray:
        """Quantiles of each ENU coordinate of the mixture: (L, N, Q, 3) m at ``levels`` (L,) in (0, 1),
        from ``n_samples`` draws per aircraft (:meth:`sample`)."""
        lv = np.asarray(levels, float)
        if np.any((lv <= 0) | (lv >= 1)):
            raise ValueError(f"levels must lie in (0, 1), got {levels}")
        return np.quantile(self.sample(rng, n_samples), lv, axis=1)


#: Path kinds of :func:`inputs_from_update` (the indices of :attr:`ForecastInputs.kind`): the
#: tracker's intent paths, its mode-only propagation (aircraft without a path) and the
#: dead-reckoning straight line appended to every aircraft.
UPDATE_KINDS = ("intent", "mode_only", "cv")


def inputs_from_update(update, from_now: bool = True) -> tuple[ForecastInputs, np.ndarray]:
    """The path side of the forecast of every aircraft of one tracker update.

    Parameters
    ----------
    update : hier_intent.inference.tracker.IntentUpdate
        Its ``prediction``: the intent paths (``paths.path_positions`` (n, Q, 3) m,
        ``path_aircraft``, ``path_probability``), the mode-only propagation of every aircraft and
        the straight line of its filtered velocity (``state_only``).
    from_now : bool
        Prepend look-ahead 0 s at the current estimated position (``kinematics.position``) when
        the update's look-ahead times do not hold it (a conflict is checked from now on).

    Returns
    -------
    inputs : ForecastInputs
        One window per aircraft with an estimate (``update.valid``): its intent paths (kind 0,
        probabilities renormalised) or, without a path, its mode-only propagation (kind 1), and
        the straight line as kind 2 (``"cv"``, :data:`UPDATE_KINDS`) — the dead-reckoning path
        whose share the forecast errors learned (``blend_kind="cv"``).
    rows : (N,) int
        The rows of ``update`` (aircraft) the windows are.
    """
    pr = update.prediction
    valid = np.asarray(update.valid, bool)
    rows = np.flatnonzero(valid)
    B, Q = valid.size, pr.lookahead_s.size
    pa = np.asarray(pr.paths.path_aircraft, np.int64)
    order = np.argsort(pa, kind="stable")
    pa_s = pa[order]
    rank = np.arange(pa_s.size) - np.searchsorted(pa_s, pa_s)  # path's rank within its aircraft
    counts = np.bincount(pa, minlength=B)
    C = int(max(counts.max(initial=0), 1)) + 1
    M, W, K = np.zeros((B, C, Q, 3)), np.zeros((B, C)), np.full((B, C), -1, np.int64)
    M[pa_s, rank] = np.asarray(pr.paths.path_positions, float).reshape(-1, Q, 3)[order]
    W[pa_s, rank] = np.asarray(pr.paths.path_probability, float)[order]
    K[pa_s, rank] = 0
    none = counts == 0
    M[none, 0], W[none, 0], K[none, 0] = pr.mode_only[none], 1.0, 1
    M[:, -1], W[:, -1], K[:, -1] = pr.state_only, 1.0, 2
    W[:, :-1] /= np.where(W[:, :-1].sum(1, keepdims=True) > 0, W[:, :-1].sum(1, keepdims=True), 1.0)
    W /= W.sum(1, keepdims=True)
    la = np.asarray(pr.lookahead_s, float)
    if from_now and not np.any(la == 0.0):
        now = np.broadcast_to(np.asarray(update.kinematics.position, float)[:, None, None, :], (B, C, 1, 3))
        M, la = np.concatenate([now, M], axis=2), np.r_[0.0, la]
    return ForecastInputs(la, M[rows], W[rows], K[rows]), rows
