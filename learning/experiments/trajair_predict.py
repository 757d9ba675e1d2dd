"""Best-of-K path sets for the TrajAirNet protocol: a candidate pool chosen for coverage (issue 7).

The protocol scores the best of K = 5 predicted paths. The K most probable intent paths of
the tracker are often near-copies (same next states, ``docs/trajair.md``), and an aircraft the
classifier calls non-complying gets one mode-only path. Here every window gets a **pool** of
candidate paths from several sources, a **predictive mixture** over the pool, and the K paths
scored — the K most probable distinct paths of that mixture, or K chosen for coverage:

1. Sources (:data:`SOURCES`): ``intent`` — the learned model's paths (weight within the
   source ∝ path probability); ``faa`` — the unlearned FAA-pattern model's paths
   (:func:`hier_intent.faa_pattern.faa_pattern_model`, same tracker); ``mode_only`` — the
   tracker's mode propagation (thesis §5.4.1); and the manoeuvre hypotheses of
   :func:`maneuver_paths` (constant velocity, the observed turn rate, half-standard-rate turns
   both ways, 90° and 180° standard-rate turns both ways then straight — the right-angle legs
   of a traffic pattern and the downwind-to-final reversal, FAA AIM 4-3-2). Missing sources (no
   intent path) simply drop out.
2. Mixture p(y) = Σ_c w_c Π_q N(y_q; x_{c,q}, σ_q² I₃), w_c = π_s(c) p_c / Σ (p_c: weight
   within source s(c)); π (source weights) and σ_q (per look-ahead) are fitted by EM on windows
   of the **training** split (:func:`fit_source_weights`) — nothing is tuned on the test split —
   and gated by the flight regime (:func:`flight_regime`: height band relative to the pattern
   altitude × slow/fast; :func:`fit_regime_weights`, shrunk toward the all-window π).
3. The K paths scored. **Most probable distinct paths** (:func:`select_most_probable`, the
   protocol's "5 most probable" read literally): candidates closer than a resolution d (mean
   3-D separation over the look-ahead points) are one path whose probability is their summed
   weight w_c; the K of largest probability are scored (greedy partition by neighbourhood mass,
   each represented by its most probable member). Near-copies (an intent path and an FAA path
   that coincide) then no longer take several of the K places. d is chosen on the training
   windows by 2-fold cross-fitting over flights (:func:`choose_resolution`); d = 0 is the K
   candidates of largest weight. **Coverage** (:func:`select_coverage`, a named alternative):
   greedy weighted K-medoids, minimising Σ_c w_c min_{k∈S} ADE(x_c, x_k) — the mixture's
   expected best-of-K ADE with the candidates standing in for the future; not the K most probable.

Distances and errors in m (ENU); time in s; turn rate ψ̇ > 0 to the right (``hier_intent.units``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.special import logsumexp

from hier_intent.dynamics import turn_arc
from hier_intent.units import DEG

__all__ = ["SOURCES", "MANEUVERS", "REGIMES", "flight_regime", "RegimeWeights", "fit_regime_weights",
           "maneuver_paths", "observed_kinematics", "CandidatePool", "pool_from_predictions",
           "fit_source_weights", "SourceWeights", "select_coverage", "best_of_selected", "DistinctPaths",
           "select_most_probable", "candidate_distances", "pool_distances", "best_of_paths",
           "choose_resolution", "RESOLUTION_GRID_M", "ABLATION_SETS", "restrict_pool", "turning_deg",
           "LOOP_DEG"]

#: Manoeuvre hypotheses: (name, turn rate rad/s (> 0 right), turn duration s (inf = keep turning)).
#: "observed" uses the turn rate measured over the window. Half standard rate 1.5°/s, standard 3°/s.
MANEUVERS = (("cv", 0.0, np.inf), ("observed_turn", np.nan, np.inf), ("left_1.5", -1.5 * DEG, np.inf),
             ("right_1.5", 1.5 * DEG, np.inf), ("left_90", -3.0 * DEG, 30.0), ("right_90", 3.0 * DEG, 30.0),
             ("left_180", -3.0 * DEG, 60.0), ("right_180", 3.0 * DEG, 60.0))
#: Candidate sources (index = source id).
SOURCES = ("intent", "faa", "mode_only") + tuple(m[0] for m in MANEUVERS)
#: Candidates kept per window from the intent / FAA sources (most probable first).
MAX_INTENT, MAX_FAA = 21, 10


def observed_kinematics(obs: np.ndarray) -> dict:
    """Velocity, heading and turn rate from the observed 1-s positions of each window.

    Parameters
    ----------
    obs : (N, n_obs, 3) m, n_obs ≥ 3
        Observed positions at 1 s.

    Returns
    -------
    dict
        ``position`` (N, 3) last observation; ``turn_rate`` (N,) rad/s: heading change between
        the chords of the first and the last h = ⌊(n_obs − 1)/2⌋ s over their separation;
        ``speed`` (N,) m/s and ``heading`` (N,) rad (from north, clockwise) at the last report:
        the last chord corrected to the arc of that turn rate (length / sinc(ψ̇h/2), direction
        + ψ̇h/2); ``vz`` (N,) m/s over the window. Exact for a constant turn at constant speed.
    """
    obs = np.asarray(obs, float)
    if obs.ndim != 3 or obs.shape[1] < 3 or obs.shape[2] != 3:
        raise ValueError(f"obs must be (N, n_obs ≥ 3, 3), got {obs.shape}")
    n = obs.shape[1] - 1
    h = n // 2
    v1 = (obs[:, h] - obs[:, 0]) / h
    v2 = (obs[:, n] - obs[:, n - h]) / h
    hd1 = np.arctan2(v1[:, 0], v1[:, 1])
    hd2 = np.arctan2(v2[:, 0], v2[:, 1])
    rate = np.angle(np.exp(1j * (hd2 - hd1))) / (n - h)  # chords centred h/2 and n − h/2: n − h apart
    # on an arc the chord over the last h s points along the heading at its middle (h/2 s before
    # the last report) and is sinc(ψ̇h/2) shorter than the arc
    chord = np.hypot(v2[:, 0], v2[:, 1])
    return {"position": obs[:, -1], "speed": chord / np.sinc(rate * h / 2.0 / np.pi),
            "heading": np.angle(np.exp(1j * (hd2 + rate * h / 2.0))), "turn_rate": rate,
            "vz": (obs[:, n, 2] - obs[:, 0, 2]) / n}


def maneuver_paths(obs: np.ndarray, lookahead_s) -> tuple[np.ndarray, tuple[str, ...]]:
    """The manoeuvre hypotheses of :data:`MANEUVERS` from each window's observed kinematics.

    Parameters
    ----------
    obs : (N, n_obs, 3) m
    lookahead_s : (Q,) s

    Returns
    -------
    paths : (N, M, Q, 3) m
        Constant speed and vertical speed; a turn at the hypothesis's rate for its duration,
        then straight along the new heading.
    names : (M,) names
    """
    kin = observed_kinematics(obs)
    t = np.asarray(lookahead_s, float)[None, :]
    V, psi, vz = kin["speed"][:, None], kin["heading"][:, None], kin["vz"][:, None]
    out = np.empty((obs.shape[0], len(MANEUVERS), t.shape[1], 3))
    for j, (_, rate, dur) in enumerate(MANEUVERS):
        w = kin["turn_rate"][:, None] if np.isnan(rate) else np.full_like(V, rate)
        tt = np.minimum(t, dur)
        de, dn = turn_arc(V, psi, w, tt)
        rest = t - tt  # straight after the turn
        de = de + V * rest * np.sin(psi + w * tt)
        dn = dn + V * rest * np.cos(psi + w * tt)
        out[:, j, :, 0] = kin["position"][:, 0, None] + de
        out[:, j, :, 1] = kin["position"][:, 1, None] + dn
        out[:, j, :, 2] = kin["position"][:, 2, None] + vz * t
    return out, tuple(m[0] for m in MANEUVERS)


@dataclass
class CandidatePool:
    """Candidate paths of N windows, padded to C per window.

    Attributes
    ----------
    paths : (N, C, Q, 3) m
    source : (N, C) int, index into :data:`SOURCES` (−1 = padding)
    weight : (N, C) within-source weight (sums to 1 over each present source of a window; 0 padding)
    """

    paths: np.ndarray
    source: np.ndarray
    weight: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.source >= 0

    def mixture_weights(self, pi: np.ndarray) -> np.ndarray:
        """w_c = π_s(c) p_c, renormalised over the sources present in each window: (N, C).
        ``pi``: (S,) for every window or (N, S) per window (regime-gated weights)."""
        pi = np.asarray(pi, float)
        src = np.maximum(self.source, 0)
        pic = pi[src] if pi.ndim == 1 else np.take_along_axis(pi, src, axis=1)
        w = np.where(self.valid, pic * self.weight, 0.0)
        tot = w.sum(axis=1, keepdims=True)
        if np.any(tot <= 0):
            raise ValueError("a window has no candidate with positive weight")
        return w / tot


def _source_block(pred: pd.DataFrame | None, n: int, Q: int, k_max: int, src_of) -> tuple:
    """(n, k_max, Q, 3) paths, (n, k_max) source, (n, k_max) weight from tracker rows (``window``,
    ``path``, ``lookahead_s``, positions, ``path_probability``, ``source``)."""
    P = np.zeros((n, k_max, Q, 3))
    S = np.full((n, k_max), -1, np.int64)
    W = np.zeros((n, k_max))
    if pred is None or not len(pred):
        return P, S, W
    g = pred.sort_values(["window", "path_probability", "path", "lookahead_s"],
                         ascending=[True, False, True, True], kind="stable")
    pos = g[["east_m", "north_m", "alt_m"]].to_numpy(float).reshape(-1, Q, 3)
    win = g["window"].to_numpy(np.int64)[::Q]
    prob = g["path_probability"].to_numpy(float)[::Q]
    src = src_of(g["source"].to_numpy()[::Q])
    rank = pd.Series(win).groupby(win).cumcount().to_numpy()
    keep = (rank < k_max) & (src >= 0) & np.isfinite(pos).all(axis=(1, 2)) & (prob > 0)
    win, rank, pos, prob, src = win[keep], rank[keep], pos[keep], prob[keep], src[keep]
    if np.any((win < 0) | (win >= n)):
        raise ValueError("window index out of range in the tracker predictions")
    P[win, rank] = pos
    S[win, rank] = src
    W[win, rank] = prob
    # normalise within each (window, source)
    for s in np.unique(src):
        m = S == s
        tot = np.where(m, W, 0.0).sum(axis=1, keepdims=True)
        W = np.where(m, W / np.where(tot > 0, tot, 1.0), W)
    return P, S, W


def pool_from_predictions(obs: np.ndarray, lookahead_s, learned: pd.DataFrame | None,
                          faa: pd.DataFrame | None = None) -> CandidatePool:
    """The candidate pool of each window (module docstring, item 1).

    Parameters
    ----------
    obs : (N, n_obs, 3) m
        Observed positions (manoeuvre hypotheses).
    lookahead_s : (Q,) s
    learned, faa : DataFrame or None
        Tracker predictions (``hier_intent.inference.tracker.predict_reports`` rows at each window's last
        observation, with an int ``window`` column in [0, N)) of the learned and the FAA-pattern
        model. Learned ``intent`` rows → source ``intent`` (≤ :data:`MAX_INTENT`), its
        ``mode_only`` rows → ``mode_only``; FAA ``intent`` rows → ``faa`` (≤ :data:`MAX_FAA`;
        its mode-only rows repeat the learned one and are dropped).

    Returns
    -------
    CandidatePool
    """
    obs = np.asarray(obs, float)
    n, Q = obs.shape[0], len(lookahead_s)
    sid = {s: i for i, s in enumerate(SOURCES)}
    def learned_src(a):
        a = np.asarray(a)
        return np.where(a == "intent", sid["intent"], np.where(a == "mode_only", sid["mode_only"], -1)).astype(np.int64)

    faa_src = lambda a: np.where(np.asarray(a) == "intent", sid["faa"], -1).astype(np.int64)  # noqa: E731
    blocks = [_source_block(learned, n, Q, MAX_INTENT, learned_src), _source_block(faa, n, Q, MAX_FAA, faa_src)]
    M, names = maneuver_paths(obs, lookahead_s)
    blocks.append((M, np.tile(np.array([sid[m] for m in names], np.int64), (n, 1)), np.ones((n, len(names)))))
    P = np.concatenate([b[0] for b in blocks], axis=1)
    S = np.concatenate([b[1] for b in blocks], axis=1)
    W = np.concatenate([b[2] for b in blocks], axis=1)
    return CandidatePool(P, S, W)


@dataclass
class SourceWeights:
    """Fitted mixture parameters: ``pi`` (len(SOURCES),) source weights, ``sigma_m`` (Q,) per
    look-ahead, ``log_likelihood`` per EM iteration, ``n_windows`` used."""

    pi: np.ndarray
    sigma_m: np.ndarray
    log_likelihood: list = field(default_factory=list)
    n_windows: int = 0

    def to_dict(self) -> dict:
        return {"pi": {s: float(p) for s, p in zip(SOURCES, self.pi)}, "sigma_m": [float(v) for v in self.sigma_m],
                "n_windows": int(self.n_windows), "em_iterations": len(self.log_likelihood),
                "log_likelihood_per_window": float(self.log_likelihood[-1] / max(self.n_windows, 1))
                if self.log_likelihood else float("nan")}


def _log_component(pool: CandidatePool, fut: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """log Π_q N(y_q; x_cq, σ_q² I₃) (N, C) and the squared errors (N, C, Q)."""
    d2 = ((pool.paths - fut[:, None]) ** 2).sum(-1)  # (N, C, Q)
    lc = -0.5 * (d2 / sigma ** 2).sum(-1) - 3.0 * np.log(2 * np.pi * sigma ** 2).sum() / 2.0
    return np.where(pool.valid, lc, -np.inf), d2


def fit_source_weights(pool: CandidatePool, fut: np.ndarray, n_iter: int = 50, tol: float = 1e-6,
                       sigma0_m: float = 500.0, prior_pi: np.ndarray | None = None,
                       prior_windows: float = 0.0) -> SourceWeights:
    """EM for the source weights π and per-look-ahead σ_q of the predictive mixture (item 2).

    E step: responsibilities r_c ∝ w_c(π) Π_q N(y_q; x_cq, σ_q²) (log space). M step: σ_q² ←
    Σ r_c d²_cq / (3 N); π from the stationarity condition of the log-likelihood
    Σ_n [log Σ_s π_s L_ns − log Σ_{s present in n} π_s] (windows renormalise over the sources
    they have): π_s ← Σ_n R_ns / Σ_n ([s present in n] / Σ_{s' present in n} π_s'), R_ns the
    responsibility of source s — ordinary mixture EM when every window has every source. With a
    Dirichlet prior of ``prior_windows`` κ pseudo-windows at ``prior_pi`` π⁰ (MAP, the shrinkage
    of :func:`fit_regime_weights`): π_s ← (Σ_n R_ns + κπ⁰_s) / (Σ_n [s present]/Σ π_present + κ).

    Parameters
    ----------
    pool : CandidatePool, N windows
    fut : (N, Q, 3) m
        What the aircraft flew.

    Returns
    -------
    SourceWeights
    """
    fut = np.asarray(fut, float)
    if fut.shape != pool.paths.shape[:1] + pool.paths.shape[2:]:
        raise ValueError(f"fut must be (N, Q, 3) = {pool.paths.shape[:1] + pool.paths.shape[2:]}, got {fut.shape}")
    N = fut.shape[0]
    if N == 0:
        raise ValueError("no window to fit the source weights on")
    S = len(SOURCES)
    onehot = np.stack([pool.source == s for s in range(S)], axis=-1)  # (N, C, S)
    present = onehot.any(axis=1)  # (N, S)
    pi = np.full(S, 1.0 / S)
    sigma = np.full(fut.shape[1], float(sigma0_m))
    lls: list[float] = []
    for _ in range(int(n_iter)):
        w = pool.mixture_weights(pi)
        lc, d2 = _log_component(pool, fut, sigma)
        with np.errstate(divide="ignore"):
            lj = np.log(w) + lc
        ll = logsumexp(lj, axis=1)  # (N,)
        r = np.exp(lj - ll[:, None])  # (N, C)
        lls.append(float(ll.sum()))
        R = np.einsum("nc,ncs->ns", r, onehot)  # responsibility per source
        norm = (present * pi[None]).sum(axis=1, keepdims=True)  # π mass present in each window
        num, den = R.sum(0), (present / norm).sum(0)
        if prior_pi is not None and prior_windows > 0:
            num, den = num + prior_windows * np.asarray(prior_pi, float), den + prior_windows
        pi_new = np.where(den > 0, num / np.maximum(den, 1e-300), 0.0)
        pi = pi_new / pi_new.sum()
        sigma = np.sqrt(np.maximum(np.einsum("nc,ncq->q", r, d2) / (3.0 * N), 1.0))
        if len(lls) > 1 and abs(lls[-1] - lls[-2]) <= tol * abs(lls[-2]):
            break
    return SourceWeights(pi=pi, sigma_m=sigma, log_likelihood=lls, n_windows=N)


#: Flight regimes gating the source weights: height band (relative to the airport's pattern
#: altitude h_p: < h_p/2 "low", ≤ 1.3 h_p "pattern", above) × ground speed (≤ SLOW_MPS "slow").
REGIMES = ("low_slow", "low_fast", "pattern_slow", "pattern_fast", "above_slow", "above_fast")
#: Slow / fast boundary, m/s: 35 m/s ≈ 68 kt, about the final-approach speed of a light single.
SLOW_MPS = 35.0
#: Dirichlet pseudo-windows pulling each regime's weights toward the all-window weights.
PRIOR_WINDOWS = 50.0


def flight_regime(obs: np.ndarray, pattern_altitude_m: float) -> np.ndarray:
    """Regime index into :data:`REGIMES` of each window: (N,) int, from the last observed height
    above the field and the ground speed of :func:`observed_kinematics`."""
    if not pattern_altitude_m > 0:
        raise ValueError(f"pattern_altitude_m must be > 0, got {pattern_altitude_m}")
    kin = observed_kinematics(obs)
    band = np.digitize(kin["position"][:, 2], [0.5 * pattern_altitude_m, 1.3 * pattern_altitude_m])
    return (2 * band + (kin["speed"] > SLOW_MPS)).astype(np.int64)


@dataclass
class RegimeWeights:
    """Source weights per flight regime: ``overall`` (all windows) and ``by_regime`` (MAP with
    ``prior_windows`` pseudo-windows at ``overall.pi``; a regime without training windows uses
    ``overall``)."""

    overall: SourceWeights
    by_regime: dict
    prior_windows: float
    #: resolution d (m) of the most probable distinct paths (:func:`choose_resolution`) and the
    #: cross-fitted training minADE_K (km) per candidate d it was chosen from
    resolution_m: float = 0.0
    resolution_choice: dict = field(default_factory=dict)

    def pi_for(self, regime: np.ndarray) -> np.ndarray:
        """(N, S) source weights of windows in ``regime`` (N,)."""
        tab = np.stack([self.by_regime[r].pi if r in self.by_regime else self.overall.pi for r in range(len(REGIMES))])
        return tab[np.asarray(regime, np.int64)]

    def to_dict(self) -> dict:
        d = self.overall.to_dict()
        d["prior_windows"] = float(self.prior_windows)
        d["resolution_m"] = float(self.resolution_m)
        d["resolution_choice_minADE_km"] = {f"{k:g}": round(float(v), 4) for k, v in self.resolution_choice.items()}
        d["by_regime"] = {REGIMES[r]: {"n_windows": int(w.n_windows), "pi": {s: round(float(p), 4) for s, p in
                                                                            zip(SOURCES, w.pi)}}
                          for r, w in sorted(self.by_regime.items())}
        return d


def fit_regime_weights(pool: CandidatePool, fut: np.ndarray, regime: np.ndarray,
                       prior_windows: float = PRIOR_WINDOWS) -> RegimeWeights:
    """:func:`fit_source_weights` on all windows, then per regime shrunk toward it (MAP, Dirichlet
    of ``prior_windows`` pseudo-windows): the mixture gated by the flight regime."""
    regime = np.asarray(regime, np.int64)
    if regime.shape != pool.source.shape[:1]:
        raise ValueError(f"regime must be ({pool.source.shape[0]},), got {regime.shape}")
    overall = fit_source_weights(pool, fut)
    by = {}
    for r in np.unique(regime):
        m = regime == r
        sub = CandidatePool(pool.paths[m], pool.source[m], pool.weight[m])
        by[int(r)] = fit_source_weights(sub, fut[m], prior_pi=overall.pi, prior_windows=prior_windows)
    return RegimeWeights(overall, by, float(prior_windows))


def select_coverage(pool: CandidatePool, w: np.ndarray, k: int, chunk: int = 256,
                    distances: np.ndarray | None = None) -> np.ndarray:
    """Greedy weighted K-medoids over each window's candidates (module docstring, item 3).

    Parameters
    ----------
    pool : CandidatePool (N windows, C candidates)
    w : (N, C) mixture weights (0 for padding)
    k : int ≥ 1
    distances : (N, C, C) m, optional
        :func:`pool_distances` of ``pool``, when already computed.

    Returns
    -------
    (N, k) int
        Candidate indices, in selection order; −1 where a window has fewer than k candidates.
    """
    if int(k) < 1:
        raise ValueError(f"k must be ≥ 1, got {k}")
    N, C = w.shape
    out = np.full((N, int(k)), -1, np.int64)
    for c0 in range(0, N, int(chunk)):
        sl = slice(c0, min(c0 + int(chunk), N))
        P, ww, ok = pool.paths[sl], w[sl], pool.valid[sl]
        D = candidate_distances(P) if distances is None else distances[sl]  # (n, C, C) ADE between candidates
        cur = np.full(ww.shape, np.inf)
        chosen = np.zeros(ww.shape, bool)
        rows = np.arange(ww.shape[0])
        for j in range(int(k)):
            cost = (ww[:, :, None] * np.minimum(cur[:, :, None], D)).sum(axis=1)  # (n, C): cost if j added
            cost = np.where(ok & ~chosen, cost, np.inf)
            best = np.argmin(cost, axis=1)
            has = np.isfinite(cost[rows, best])
            out[sl][has, j] = best[has]
            chosen[rows[has], best[has]] = True
            cur = np.where(has[:, None], np.minimum(cur, D[rows, :, best]), cur)
    return out


def best_of_selected(pool: CandidatePool, sel: np.ndarray, fut: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """min ADE and min FDE (m) per window over the selected candidates: (N,), (N,)."""
    N = sel.shape[0]
    P = pool.paths[np.arange(N)[:, None], np.maximum(sel, 0)]  # (N, k, Q, 3)
    e = np.linalg.norm(P - fut[:, None], axis=-1)
    e = np.where((sel >= 0)[:, :, None], e, np.inf)
    return e.mean(-1).min(1), e[:, :, -1].min(1)


def candidate_distances(paths: np.ndarray) -> np.ndarray:
    """Mean 3-D separation over the look-ahead points between every two candidates of each
    window (the ADE of one path taken as the other's future): (n, C, C) m from (n, C, Q, 3)."""
    return np.linalg.norm(paths[:, :, None] - paths[:, None, :], axis=-1).mean(-1)


def pool_distances(pool: CandidatePool, chunk: int = 256) -> np.ndarray:
    """:func:`candidate_distances` of every window of a pool, (N, C, C) m, computed in chunks."""
    N, C = pool.source.shape
    if N == 0:
        return np.zeros((0, C, C))
    return np.concatenate([candidate_distances(pool.paths[c0:c0 + chunk]) for c0 in range(0, N, chunk)])


@dataclass
class DistinctPaths:
    """The K most probable distinct paths of each window (:func:`select_most_probable`).

    Attributes
    ----------
    index : (N, K) int
        Candidate standing for each distinct path (the most probable member's index, −1 = none).
    probability : (N, K)
        Mixture probability of each distinct path: the summed weight of the candidates merged
        into it (non-increasing along K; the K values sum to ≤ 1).
    n_merged : (N, K) int
        Candidates merged into each distinct path.
    paths : (N, K, Q, 3) m
        The path scored: the lead candidate (``representative="mode"``) or the weighted mean of the
        merged candidates (``"mean"``); 0 where ``index`` is −1.
    """

    index: np.ndarray
    probability: np.ndarray
    n_merged: np.ndarray
    paths: np.ndarray


def select_most_probable(pool: CandidatePool, w: np.ndarray, k: int, resolution_m: float = 0.0,
                         representative: str = "mode", chunk: int = 256,
                         distances: np.ndarray | None = None) -> DistinctPaths:
    """The ``k`` most probable distinct paths of the predictive mixture (the protocol read literally).

    Candidates c, c' closer than the resolution d (mean separation D(c, c') over the look-ahead,
    :func:`candidate_distances`) are one path at that resolution. Greedy partition, in order of
    probability: the next distinct path is the remaining candidate of largest neighbourhood mass
    m_c = Σ_{c' remaining, D(c, c') ≤ d} w_c' (ties: the larger own weight); its probability is
    m_c, and those neighbours are removed. With d = 0 this is the ``k`` candidates of largest
    weight w_c (exact duplicates merged). Only the weights and the candidates enter — never the future.

    Parameters
    ----------
    pool : CandidatePool (N windows, C candidates)
    w : (N, C) mixture weights (:meth:`CandidatePool.mixture_weights`; 0 for padding)
    k : int ≥ 1
    resolution_m : float ≥ 0, m
    representative : ``"mode"`` (the lead candidate) or ``"mean"`` (weighted mean of the merged ones)
    distances : (N, C, C) m, optional
        :func:`candidate_distances` of the pool's paths, when already computed (the same values;
        :func:`choose_resolution` reuses them over its grid).

    Returns
    -------
    DistinctPaths
    """
    if int(k) < 1:
        raise ValueError(f"k must be ≥ 1, got {k}")
    if not resolution_m >= 0:
        raise ValueError(f"resolution_m must be ≥ 0, got {resolution_m}")
    if representative not in ("mode", "mean"):
        raise ValueError(f"representative must be 'mode' or 'mean', got {representative!r}")
    w = np.asarray(w, float)
    if w.shape != pool.source.shape:
        raise ValueError(f"w must be {pool.source.shape}, got {w.shape}")
    N, C = w.shape
    K = int(k)
    idx = np.full((N, K), -1, np.int64)
    prob = np.zeros((N, K))
    nm = np.zeros((N, K), np.int64)
    out = np.zeros((N, K) + pool.paths.shape[2:])
    for c0 in range(0, N, int(chunk)):
        sl = slice(c0, min(c0 + int(chunk), N))
        P, ww = pool.paths[sl], np.where(pool.valid[sl], w[sl], 0.0)
        near = (candidate_distances(P) if distances is None else distances[sl]) <= resolution_m  # (n, C, C)
        rem = pool.valid[sl] & (ww > 0)
        rows = np.arange(ww.shape[0])
        for j in range(K):
            members = near & rem[:, None, :]  # (n, C, C'): c' remaining within d of c
            mass = np.where(rem, (members * ww[:, None, :]).sum(-1), -np.inf)
            top = mass.max(axis=1, keepdims=True)
            has = np.isfinite(top[:, 0])
            lead = np.argmax(np.where(rem & (mass >= top * (1.0 - 1e-12)), ww, -1.0), axis=1)
            mem = members[rows, lead] & has[:, None]  # (n, C)
            r = rows[has]
            idx[sl][r, j] = lead[has]
            prob[sl][r, j] = mass[r, lead[has]]
            nm[sl][r, j] = mem[has].sum(1)
            if representative == "mode":
                out[sl][r, j] = P[r, lead[has]]
            else:
                wm = np.where(mem, ww, 0.0)[has]
                out[sl][r, j] = np.einsum("nc,ncqd->nqd", wm / wm.sum(1, keepdims=True), P[r])
            rem = rem & ~mem
    return DistinctPaths(idx, prob, nm, out)


def best_of_paths(paths: np.ndarray, valid: np.ndarray, fut: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """min ADE and min FDE (m) per window over K paths (N, K, Q, 3) where ``valid`` (N, K): (N,), (N,)."""
    e = np.linalg.norm(paths - fut[:, None], axis=-1)
    e = np.where(valid[:, :, None], e, np.inf)
    return e.mean(-1).min(1), e[:, :, -1].min(1)


#: Candidate resolutions d (m) of the distinct paths, searched by :func:`choose_resolution`.
RESOLUTION_GRID_M = (0.0, 50.0, 100.0, 150.0, 200.0, 300.0, 400.0, 500.0, 600.0, 800.0, 1000.0)


def choose_resolution(pool: CandidatePool, fut: np.ndarray, regime: np.ndarray, groups: np.ndarray, k: int,
                      grid=RESOLUTION_GRID_M, prior_windows: float = PRIOR_WINDOWS,
                      distances: np.ndarray | None = None) -> tuple[float, dict]:
    """The resolution d of :func:`select_most_probable`, chosen on **training** windows by 2-fold
    cross-fitting over flights: the regime weights (:func:`fit_regime_weights`) are fitted on one
    fold's windows and the ``k`` most probable distinct paths scored on the other's, both ways;
    d = the grid value of least pooled minADE_K (ties → the smaller d). Folds alternate over the
    sorted distinct ``groups`` (flight ids); with a single group both folds are that group (in-sample).

    Parameters
    ----------
    pool : CandidatePool, N training windows
    fut : (N, Q, 3) m
    regime : (N,) int
    groups : (N,) flight of each window (windows of one flight stay in one fold)
    k : int
    grid : candidate d values, m
    distances : (N, C, C) m, optional
        :func:`pool_distances` of ``pool``, when already computed.

    Returns
    -------
    d : float, m
    table : dict d → cross-fitted minADE_K (km)
    """
    groups = np.asarray(groups)
    if groups.shape != pool.source.shape[:1]:
        raise ValueError(f"groups must be ({pool.source.shape[0]},), got {groups.shape}")
    grid = sorted(float(g) for g in grid)
    if not grid or grid[0] < 0:
        raise ValueError("grid must hold resolutions ≥ 0")
    u, inv = np.unique(groups, return_inverse=True)
    fold = (np.arange(u.size) % 2)[inv]
    folds = [(fold != f, fold == f) for f in (0, 1)] if u.size > 1 else [(fold == 0, fold == 0)]
    tot = np.zeros(len(grid))
    n = 0
    for fit, score in folds:
        rw = fit_regime_weights(CandidatePool(pool.paths[fit], pool.source[fit], pool.weight[fit]), fut[fit],
                                regime[fit], prior_windows=prior_windows)
        sub = CandidatePool(pool.paths[score], pool.source[score], pool.weight[score])
        w = sub.mixture_weights(rw.pi_for(regime[score]))
        D = pool_distances(sub) if distances is None else distances[score]
        for i, d in enumerate(grid):
            dp = select_most_probable(sub, w, k, d, distances=D)
            tot[i] += best_of_paths(dp.paths, dp.index >= 0, fut[score])[0].sum()
        n += int(score.sum())
    ade = tot / n / 1000.0
    best = int(np.argmin(ade))  # first minimum = smallest d
    return grid[best], {d: float(a) for d, a in zip(grid, ade)}


#: Candidate sets of the ablation (issue 22, item 1): the sources each set draws from.
ABLATION_SETS = {
    "intent": ("intent",),
    "intent+faa": ("intent", "faa"),
    "intent+mode_only": ("intent", "mode_only"),
    "intent+primitives": ("intent",) + tuple(m[0] for m in MANEUVERS),
    "intent+faa+mode_only": ("intent", "faa", "mode_only"),
    "all": SOURCES,
}


def restrict_pool(pool: CandidatePool, sources) -> CandidatePool:
    """The pool with only the candidates of ``sources`` (names of :data:`SOURCES`); a window left
    without a candidate keeps its mode-only one (the tracker's own fallback, §5.4.1)."""
    bad = sorted(set(sources) - set(SOURCES))
    if bad:
        raise ValueError(f"unknown candidate sources {bad}; sources: {list(SOURCES)}")
    keep = np.isin(pool.source, [SOURCES.index(s) for s in sources])
    empty = ~keep.any(axis=1, keepdims=True)
    keep |= empty & (pool.source == SOURCES.index("mode_only"))
    return CandidatePool(pool.paths, np.where(keep, pool.source, -1), np.where(keep, pool.weight, 0.0))


#: A path "loops" when it turns through more than this many degrees (issue 22, item 3).
LOOP_DEG = 300.0


def turning_deg(start: np.ndarray, paths: np.ndarray, min_step_m: float = 20.0) -> np.ndarray:
    """Total absolute heading change (°) along sampled paths, from the heading of arrival at the
    first point (the chord from ``start``).

    Parameters
    ----------
    start : (..., 2 or 3) m
        Position the paths start from (the last observation); its leading dimensions broadcast
        against those of ``paths``.
    paths : (..., Q, 2 or 3) m
        Sampled positions (east, north first).
    min_step_m : float
        Chords shorter than this (hovering, on the ground) carry no heading and are skipped.

    Returns
    -------
    (...,) degrees: Σ |Δψ| between successive chords, each change wrapped to (−180°, 180°].
    """
    paths = np.asarray(paths, float)[..., :2]
    st = np.broadcast_to(np.asarray(start, float)[..., None, :2], paths.shape[:-2] + (1, 2))
    xy = np.concatenate([st, paths], axis=-2)
    d = np.diff(xy, axis=-2)
    ok = np.hypot(d[..., 0], d[..., 1]) >= min_step_m
    psi = np.arctan2(d[..., 0], d[..., 1])
    # carry the last defined heading over skipped chords: change counted between defined ones
    idx = np.where(ok, np.arange(psi.shape[-1]), -1)
    idx = np.maximum.accumulate(idx, axis=-1)
    prev = np.take_along_axis(psi, np.maximum(idx, 0), axis=-1)
    dpsi = np.angle(np.exp(1j * (psi[..., 1:] - prev[..., :-1])))
    valid = ok[..., 1:] & (idx[..., :-1] >= 0)
    return np.degrees(np.where(valid, np.abs(dpsi), 0.0).sum(-1))
