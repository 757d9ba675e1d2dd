"""Probability of loss of separation between two aircraft from their predictive mixtures (issue 19).

``docs/forecast.md``. For a pair (a, b) tracked together, P(LoS within T) is the probability that
at some time τ ∈ [0, T] both the horizontal distance is below ``sep_h_m`` (default 0.5 NM) and
the vertical distance below ``sep_v_m`` (default 500 ft). It is estimated by Monte Carlo from
the two :class:`hier_intent.inference.forecast.ForecastMixture` objects:

* **The two aircraft are treated as independent**: a's and b's futures are drawn separately
  (no interaction — neither pilot reacts to the other — and no shared error such as wind);
* each draw is a whole future path (:meth:`ForecastMixture.sample` with ``joint=True``: one
  path per draw, its error growing coherently with look-ahead), known at the mixture's
  look-ahead times and taken as straight between them;
* a draw is a loss of separation when, on any segment between consecutive look-ahead times
  ≤ T, the times with horizontal distance < ``sep_h_m`` and those with vertical distance
  < ``sep_v_m`` overlap (:func:`segments_lose_separation`: exact for piecewise-linear motion).

:func:`straight_line_miss` is the closest-point-of-approach baseline (TCAS-like: both aircraft
on straight lines at their current velocity). Everything is vectorised over pairs; positions
ENU m, velocities m/s, times s (``hier_intent.units``).
"""

from __future__ import annotations

import numpy as np

from hier_intent.units import FT, NM

__all__ = ["SEP_H_M", "SEP_V_M", "HORIZON_S", "AIRBORNE_M", "MISS_CAP", "pairwise_loss_of_separation", "update_conflicts", "segments_lose_separation", "normalised_miss",
           "loss_of_separation_probability",
           "straight_line_miss"]

#: Default separation minima: 0.5 NM horizontal, 500 ft vertical; default horizon T = 120 s.
SEP_H_M, SEP_V_M, HORIZON_S = 0.5 * NM, 500.0 * FT, 120.0
#: Height above the field (m) above which an aircraft counts as airborne (the TrajAir labels' rule).
AIRBORNE_M = 100.0
#: Cap of the normalised miss averaged by :func:`loss_of_separation_probability` (``with_miss``).
MISS_CAP = 1000.0


def segments_lose_separation(d0: np.ndarray, d1: np.ndarray, sep_h_m: float = SEP_H_M,
                             sep_v_m: float = SEP_V_M) -> np.ndarray:
    """Whether relative motion from d0 to d1 (straight, uniform) loses separation on the way.

    Parameters
    ----------
    d0, d1 : (..., 3) m
        Relative position b − a at the start and the end of a segment.

    Returns
    -------
    (...,) bool
        True when some s ∈ [0, 1] has |h(s)| < sep_h_m and |z(s)| < sep_v_m, with
        d(s) = d0 + s (d1 − d0): the roots of the quadratic |h(s)|² = sep_h_m² and of the linear
        |z(s)| = sep_v_m bound two intervals whose overlap is tested.
    """
    a, b = d0[..., :2], d1[..., :2] - d0[..., :2]
    A = (b * b).sum(-1)
    B = 2.0 * (a * b).sum(-1)
    Cq = (a * a).sum(-1) - sep_h_m ** 2
    disc = B * B - 4.0 * A * Cq
    ok = disc > 0
    sq = np.sqrt(np.where(ok, disc, 0.0))
    Aa = np.where(A > 0, A, 1.0)
    h_lo = np.where(A > 0, (-B - sq) / (2.0 * Aa), np.where(Cq < 0, -np.inf, np.inf))
    h_hi = np.where(A > 0, (-B + sq) / (2.0 * Aa), np.where(Cq < 0, np.inf, -np.inf))
    h_lo, h_hi = np.where(ok | (A == 0), h_lo, np.inf), np.where(ok | (A == 0), h_hi, -np.inf)
    z0, dz = d0[..., 2], d1[..., 2] - d0[..., 2]
    dzs = np.where(dz != 0, dz, 1.0)
    t1, t2 = (-sep_v_m - z0) / dzs, (sep_v_m - z0) / dzs
    v_lo = np.where(dz != 0, np.minimum(t1, t2), np.where(np.abs(z0) < sep_v_m, -np.inf, np.inf))
    v_hi = np.where(dz != 0, np.maximum(t1, t2), np.where(np.abs(z0) < sep_v_m, np.inf, -np.inf))
    lo = np.maximum(np.maximum(h_lo, v_lo), 0.0)
    hi = np.minimum(np.minimum(h_hi, v_hi), 1.0)
    return lo < hi


def normalised_miss(d: np.ndarray, sep_h_m: float = SEP_H_M, sep_v_m: float = SEP_V_M, sub: int = 10) -> np.ndarray:
    """min over time of max(h / sep_h_m, |z| / sep_v_m) along piecewise-linear relative positions.

    ``d`` (..., Q, 3) m at consecutive look-ahead times; each segment is sampled at ``sub``
    points (the minimum up to that grid). < 1 iff separation is lost (up to the grid). (...,).
    """
    s = np.linspace(0.0, 1.0, int(sub), endpoint=False)
    seg = d[..., :-1, None, :] + s[:, None] * (d[..., 1:, None, :] - d[..., :-1, None, :])  # (..., Q−1, sub, 3)
    pts = np.concatenate([seg.reshape(d.shape[:-2] + (-1, 3)), d[..., -1:, :]], axis=-2)
    return np.maximum(np.hypot(pts[..., 0], pts[..., 1]) / sep_h_m, np.abs(pts[..., 2]) / sep_v_m).min(-1)


def loss_of_separation_probability(mix_a, mix_b, rng: np.random.Generator, *, horizon_s: float = HORIZON_S,
                                   sep_h_m: float = SEP_H_M, sep_v_m: float = SEP_V_M,
                                   n_samples: int = 500, chunk: int = 256, with_miss: bool = False):
    """P(loss of separation within ``horizon_s``) for P pairs, row i of ``mix_a`` with row i of ``mix_b``.

    Parameters
    ----------
    mix_a, mix_b : ForecastMixture
        P rows each, the same look-ahead times (those ≤ ``horizon_s`` are used; include 0 s for
        the separation from now on).
    rng : numpy.random.Generator
    n_samples : int
        Independent draws per aircraft (module docstring: a and b independent).

    with_miss : bool
        Also return the mean over the draws of the normalised miss (:func:`normalised_miss`, capped
        at :data:`MISS_CAP`): a graded score that still orders pairs whose P(LoS) is 0 in the draws.

    Returns
    -------
    (P,) float in [0, 1], and with ``with_miss`` the (P,) mean capped normalised miss
    """
    la = np.asarray(mix_a.lookahead_s, float)
    if not np.array_equal(la, np.asarray(mix_b.lookahead_s, float)) or mix_a.shape[0] != mix_b.shape[0]:
        raise ValueError("the two mixtures must have the same rows (pairs) and look-ahead times")
    use = la <= horizon_s
    if use.sum() < 2:
        raise ValueError(f"need ≥ 2 look-ahead times ≤ horizon {horizon_s} s, got {la.tolist()}")
    P = mix_a.shape[0]
    out, miss = np.empty(P), np.empty(P)
    for c0 in range(0, P, int(chunk)):
        sl = slice(c0, min(c0 + int(chunk), P))
        ya = mix_a.subset(sl).sample(rng, n_samples, joint=True)[:, :, use]  # (p, S, Q', 3)
        yb = mix_b.subset(sl).sample(rng, n_samples, joint=True)[:, :, use]
        d = yb - ya
        los = segments_lose_separation(d[:, :, :-1], d[:, :, 1:], sep_h_m, sep_v_m).any(-1)  # (p, S)
        out[sl] = los.mean(1)
        if with_miss:
            miss[sl] = np.minimum(normalised_miss(d, sep_h_m, sep_v_m), MISS_CAP).mean(1)
    return (out, miss) if with_miss else out


def straight_line_miss(pos_a, vel_a, pos_b, vel_b, *, horizon_s: float = HORIZON_S, sep_h_m: float = SEP_H_M,
                       sep_v_m: float = SEP_V_M, step_s: float = 1.0) -> np.ndarray:
    """Closest-point-of-approach score on straight-line extrapolation (the TCAS-like baseline).

    Both aircraft fly on at their current velocity; the normalised miss is
    m = min_{τ ∈ [0, T]} max(h(τ) / sep_h_m, |z(τ)| / sep_v_m) over τ on a ``step_s`` grid
    (h horizontal, z vertical distance). The straight lines lose separation within T iff m < 1
    (up to the grid), so alerting on m < threshold (a smaller m: more alarming) is CPA alerting.

    Parameters
    ----------
    pos_a, vel_a, pos_b, vel_b : (P, 3) m and m/s

    Returns
    -------
    (P,) normalised miss m ≥ 0
    """
    tau = np.arange(0.0, float(horizon_s) + 1e-9, float(step_s))
    d0 = np.asarray(pos_b, float) - np.asarray(pos_a, float)
    dv = np.asarray(vel_b, float) - np.asarray(vel_a, float)
    d = d0[:, None, :] + tau[None, :, None] * dv[:, None, :]  # (P, T, 3)
    m = np.maximum(np.hypot(d[..., 0], d[..., 1]) / sep_h_m, np.abs(d[..., 2]) / sep_v_m)
    return m.min(1)


def pairwise_loss_of_separation(mixture, rng: np.random.Generator, *, airborne=None, horizon_s: float = HORIZON_S,
                                sep_h_m: float = SEP_H_M, sep_v_m: float = SEP_V_M, n_samples: int = 500):
    """P(loss of separation within ``horizon_s``) for every pair of the N aircraft of one mixture.

    Parameters
    ----------
    mixture : ForecastMixture
        N aircraft tracked together, at one time (look-ahead from now: include 0 s).
    rng : numpy.random.Generator
    airborne : (N,) bool, optional
        Only pairs of two airborne aircraft are scored (default: every aircraft).

    Returns
    -------
    pairs : (P, 2) int
        Rows (i, j), i < j, of the pairs scored.
    p : (P,) float
        :func:`loss_of_separation_probability` of each pair, vectorised over the pairs; the two
        aircraft are treated as independent.
    """
    N = mixture.shape[0]
    ok = np.ones(N, bool) if airborne is None else np.asarray(airborne, bool)
    i, j = np.triu_indices(N, 1)
    keep = ok[i] & ok[j]
    i, j = i[keep], j[keep]
    if i.size == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    p = loss_of_separation_probability(mixture.subset(i), mixture.subset(j), rng, horizon_s=horizon_s,
                                       sep_h_m=sep_h_m, sep_v_m=sep_v_m, n_samples=n_samples)
    return np.column_stack([i, j]).astype(np.int64), p


def update_conflicts(update, errors, rng: np.random.Generator, *, horizon_s: float = HORIZON_S,
                     sep_h_m: float = SEP_H_M, sep_v_m: float = SEP_V_M, airborne_m: float = AIRBORNE_M,
                     n_samples: int = 500):
    """Pairwise P(loss of separation within T) of the aircraft of one tracker update.

    Parameters
    ----------
    update : hier_intent.inference.tracker.IntentUpdate
        The aircraft tracked together, at one time.
    errors : fitted forecast errors
        An object with ``mixture(inputs) -> ForecastMixture`` for the kinds of
        :data:`hier_intent.inference.forecast.UPDATE_KINDS` with ``blend_kind="cv"``
        (:class:`hier_intent.learning.forecast_errors.ForecastErrorLearner`).
    rng : numpy.random.Generator
    airborne_m : float, m
        Both aircraft above this height (estimated altitude) for a pair to be scored.

    Returns
    -------
    DataFrame
        One row per pair: ``flight_id_a``, ``flight_id_b``, ``t`` (s, the later report time of
        the two), ``p_los``. The two aircraft are treated as independent (module docstring).
    """
    import pandas as pd

    from .forecast import inputs_from_update

    X, rows = inputs_from_update(update)
    mix = errors.mixture(X)
    alt = np.asarray(update.kinematics.position, float)[rows, 2]
    pairs, p = pairwise_loss_of_separation(mix, rng, airborne=alt > airborne_m, horizon_s=horizon_s, sep_h_m=sep_h_m,
                                           sep_v_m=sep_v_m, n_samples=n_samples)
    ids = np.asarray(update.flight_ids, dtype=object)[rows]
    t = np.asarray(update.t, float)[rows]
    return pd.DataFrame({"flight_id_a": ids[pairs[:, 0]], "flight_id_b": ids[pairs[:, 1]],
                         "t": np.maximum(t[pairs[:, 0]], t[pairs[:, 1]]), "p_los": p})
