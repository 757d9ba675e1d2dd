"""Behavior as a hidden sticky Markov chain over reports: features, emissions and the online filter.

The thesis decides complying / non-complying per report by a threshold on Q1(ŝ(1)) (algs. 3–4,
:mod:`hier_intent.inference.classifier`). Here the behavior b_t ∈ {0 = non-complying, 1 = complying}
(:data:`hier_intent.inference.classifier.NON_COMPLYING`, :data:`~hier_intent.inference.classifier.COMPLYING`) is a
two-state Markov chain, one step per report, whose emissions are features of the same pipeline
outputs (no second estimator): ``IntentTracker(search=False)`` — IMM, CUSUM, alg. 2, eq. 5.5,
Q1 (eqs. 5.6–5.16), alg. 4's k_man — the chain that :func:`hier_intent.inference.tracker.classify_reports`
runs for the threshold classifier. One pass of :func:`record_features` gives both classifiers'
inputs.

Model (per flight, reports t = 1..T)::

    b_1 ~ π0,                     π0_i = p(b_1 = i)
    b_t | b_{t−1} ~ P[b_{t−1}]    P[i, j] = p(b_t = j | b_{t−1} = i), rows sum to 1 (sticky: P_ii ≈ 1)
    y_t | b_t = i ~ e_i(y_t)      class-conditional emission (:func:`emission_log_likelihood`)

e_i is a mixture of K components; component k is a product over the D features of a censored
part and a Gaussian: e_i(y) = Σ_k w_ik Π_d [ρ_ikd if a_d else (1 − ρ_ikd) N(z_d; μ_ikd, σ_ikd²)^{c_d}],
a_d = 1 where feature d is at its bound (:data:`FEATURES`), z_d its transformed value, c_d = 0 for
binary features (only the Bernoulli part). Densities are w.r.t. the mixed counting × Lebesgue
measure, so the likelihood ratio of the two classes is well defined.

The filter (:func:`behavior_filter`) is the forward-filter kernel :func:`hier_intent.inference.hmm.forward_filter`
(thesis eq. 5.5 applied to b): P(b_t | y_1..y_t) for every report of every flight, vectorised
over flights. Each report's emission column is scaled by exp(−max_i log e_i(y_t)) — the log-sum-exp
shift, which leaves the posterior unchanged and keeps every number in [0, 1] (no underflow).
:func:`behavior_filter_step` is the same update for streaming (one report of N aircraft).

Features (raw columns of :func:`record_features`; transform and bound of :func:`transform_features`):

============================  ======  ==============================================================
name                          symbol  definition (transform z; bound a)
============================  ======  ==============================================================
``log_q1_best``               ℓ_r     log Q1(ŝ(1)), best *reachable* next state (eq. 5.24, alg. 3's
                                      test statistic); z = −log(1 − ℓ_r); a: ℓ_r = −∞
``log_q1_all``                ℓ_a     max_s log Q1(s) over every state (eq. 5.6); same transform
``has_history``               h       a non-rejected navigation history exists (binary; a: h = 0)
``t_since_misfit_s``          τ_m     s since the last history rejection (alg. 4 misfit);
                                      z = log(1 + τ_m / 1 s); a: no rejection yet on this track
``rejections_recent``         n_W     history rejections in the last W = ``window_s`` (120 s);
                                      z = log n_W; a: n_W = 0
``log_q0_mcp``                ℓ_0     log Q0 of the last navigation MCP at its best state of its kind
                                      (eqs. 5.2–5.4, alg. 2's match statistic); z = −log(1 − ℓ_0);
                                      a: no MCP yet (or no state of its kind)
``dist_airport_m``            ρ       horizontal distance of x̂ from the airport reference point, m;
                                      z = log(1 + ρ / 1 km)
``alt_agl_m``                 h_u     x̂ altitude above the field, m; z = h_u / 1 km
============================  ======  ==============================================================

(k_man, which the threshold classifier uses through p_man, eq. 5.25, is recorded too; τ_m carries
the same information in seconds.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from hier_intent.model import TCPKind

from .classifier import COMPLYING, NON_COMPLYING
from .estimation import ReportStatus
from .hmm import forward_filter, forward_filter_step
from .matching import KIND_CODES, ModelArrays, match_navigation_states

__all__ = ["FEATURES", "MODEL_FEATURES", "RECORD_COLUMNS", "FeatureMatrix", "EmissionParams", "record_features",
           "transform_features", "feature_matrix", "emission_log_likelihood", "behavior_filter",
           "behavior_filter_step", "scaled_emission", "COMPLYING", "NON_COMPLYING"]

#: Every feature (module docstring table), in column order.
FEATURES = ("log_q1_best", "log_q1_all", "has_history", "t_since_misfit_s", "rejections_recent", "log_q0_mcp",
            "dist_airport_m", "alt_agl_m")
#: The features that only read the navigation model's fit (Q1, history, rejections, Q0), not where
#: the aircraft is: for the ablation "does the model's evidence alone beat the threshold?".
MODEL_FEATURES = ("log_q1_best", "log_q1_all", "has_history", "t_since_misfit_s", "rejections_recent",
                  "log_q0_mcp")
#: Columns of :func:`record_features` (the threshold classifier's inputs first).
RECORD_COLUMNS = ("flight_id", "t", "log_q1_best", "k_man", "has_history", "log_q1_all", "t_since_misfit_s",
                  "rejections_recent", "log_q0_mcp", "dist_airport_m", "alt_agl_m")
#: Features with only the Bernoulli part (c_d = 0).
_BINARY = frozenset({"has_history"})

_RESET = (ReportStatus.INITIALISED, ReportStatus.REINIT_JUMP)
_RING = 16  # rejection times kept per aircraft for n_W (more than 16 in W count as 16)


# ====================================================================== features
def record_features(model, reports: pd.DataFrame, *, estimator_config=None, window_s: float = 120.0,
                    progress: bool = False) -> pd.DataFrame:
    """Stream every report of every flight through the classifier chain and record the features.

    The chain is :class:`hier_intent.inference.tracker.IntentTracker` with ``search=False`` fed by
    :func:`hier_intent.inference.tracker.stream_reports` — what :func:`hier_intent.inference.tracker.classify_reports`
    runs — so ``log_q1_best``, ``k_man`` and ``has_history`` equal its columns and the threshold
    classifier can be scored from these records (``hier_intent.learning.experiments.evaluation.classifier_metrics``).

    Parameters
    ----------
    model : NavigationModel
    reports : DataFrame
        Canonical reports table.
    estimator_config : EstimatorConfig, "auto" or None
        None (default): the estimator the model records, or for a model that records none the
        one chosen from ``reports`` (with a warning) — the rule of
        :func:`hier_intent.inference.tracker.resolve_config`, as :func:`~hier_intent.inference.tracker.predict_reports`
        and :func:`~hier_intent.inference.tracker.classify_reports`; ``"auto"``: re-estimated from
        ``reports`` (:func:`hier_intent.inference.tracker.estimator_for_data`).
    window_s : float, s
        W of ``rejections_recent``.
    progress : bool

    Returns
    -------
    DataFrame
        :data:`RECORD_COLUMNS`, one row per report with a state estimate (rows in stream order:
        the k-th report of every flight, k = 0, 1, …). Raw values (module docstring);
        ``t_since_misfit_s`` is NaN before the track's first rejection, ``log_q0_mcp`` NaN before
        its first navigation MCP.
    """
    from .tracker import IntentTracker, resolve_config, stream_reports

    if not window_s > 0:
        raise ValueError(f"window_s must be > 0, got {window_s}")
    trk = IntentTracker(model, resolve_config(model, None, reports, estimator_config=estimator_config, search=False))
    ma: ModelArrays = trk.ma
    goal_code = KIND_CODES[TCPKind.GOAL]
    parts = []
    for k, fids, out in stream_reports(trk, reports, progress=progress):
        if k == 0:  # the first batch holds every flight (each has a report)
            index = pd.Index(fids)
            F = len(fids)
            last_mis = np.full(F, np.nan)  # time of the last rejection
            ring = np.full((F, _RING), -np.inf)  # last rejection times (oldest overwritten)
            ring_pos = np.zeros(F, np.int64)
            last_q0 = np.full(F, np.nan)
        rows = index.get_indexer(fids)
        t = out.t
        reset = np.isin(out.status, _RESET)
        if reset.any():  # the tracker's intent memory was cleared: so is this one
            r = rows[reset]
            last_mis[r] = np.nan
            ring[r] = -np.inf
            last_q0[r] = np.nan
        obs = out.observations
        mis = obs.misfit
        if mis.any():
            r = rows[mis]
            last_mis[r] = t[mis]
            ring[r, ring_pos[r] % _RING] = t[mis]
            ring_pos[r] += 1
        mcp = (obs.kind != goal_code) & np.isfinite(obs.position).all(axis=1) if len(obs.row) else np.zeros(0, bool)
        if mcp.any():
            pos, kind, orow = obs.position[mcp], obs.kind[mcp], obs.row[mcp]
            lq0 = match_navigation_states(ma, pos, kind).log_q0  # eqs. 5.2–5.3, −inf for other kinds
            lq0 = lq0.max(axis=1) if lq0.shape[1] else np.full(len(pos), -np.inf)  # alg. 2's max
            o = np.lexsort((obs.t_change[mcp], orow))
            last = np.r_[orow[o][1:] != orow[o][:-1], True]  # the latest MCP of each aircraft
            last_q0[rows[orow[o][last]]] = lq0[o][last]
        v = out.valid
        if not v.any():
            continue
        rv = rows[v]
        pos = out.kinematics.position[v]
        n_w = ((ring[rv] >= (t[v] - window_s)[:, None]) & np.isfinite(ring[rv])).sum(axis=1)
        beh = out.behavior
        parts.append({
            "flight_id": np.asarray(fids, dtype=object)[v], "t": t[v], "log_q1_best": beh.log_q1_best[v],
            "k_man": beh.k_man[v], "has_history": out.has_history[v],
            "log_q1_all": out.next_state.log_q1[v].max(axis=1) if out.next_state.log_q1.shape[1]
            else np.full(int(v.sum()), -np.inf),
            "t_since_misfit_s": t[v] - last_mis[rv], "rejections_recent": n_w.astype(np.int64),
            "log_q0_mcp": last_q0[rv], "dist_airport_m": np.hypot(pos[:, 0], pos[:, 1]), "alt_agl_m": pos[:, 2]})
    if not parts:
        raise ValueError("no report gave a state estimate")
    return pd.concat([pd.DataFrame(p) for p in parts], ignore_index=True)[list(RECORD_COLUMNS)]


def _neglog(v):
    """z = −log(1 − ℓ) for ℓ ≤ 0 (finite entries)."""
    return -np.log1p(-np.minimum(v, 0.0))


def transform_features(records, names=FEATURES):
    """Transformed values z (R, D) and bound indicators a (R, D) (module docstring table).

    Parameters
    ----------
    records : DataFrame or mapping of arrays
        Raw feature columns (:func:`record_features`).
    names : sequence of str
        Features to use (a subset of :data:`FEATURES`, any order).

    Returns
    -------
    z : (R, D) float
        0 where at the bound.
    a : (R, D) bool
    continuous : (D,) bool
        c_d (False for binary features).

    Raises
    ------
    ValueError
        Unknown or missing feature, NaN where a value is required, ℓ > 0, negative times or counts.
    """
    names = tuple(names)
    unknown = [n for n in names if n not in FEATURES]
    if unknown or not names:
        raise ValueError(f"unknown features {unknown}; choose from {FEATURES}" if unknown else "no features given")
    if len(set(names)) != len(names):
        raise ValueError(f"repeated features in {names}")
    missing = [n for n in names if n not in records]
    if missing:
        raise ValueError(f"records lack the feature columns {missing}")
    cols = {n: np.asarray(records[n], dtype=float).reshape(-1) for n in names}
    R = len(next(iter(cols.values())))
    z = np.zeros((R, len(names)))
    a = np.zeros((R, len(names)), bool)
    for d, n in enumerate(names):
        v = cols[n]
        if n in ("log_q1_best", "log_q1_all"):
            if np.isnan(v).any() or (v > 0).any():
                raise ValueError(f"{n} must be log-likelihoods ≤ 0 (−inf allowed), got NaN or > 0")
            a[:, d] = ~np.isfinite(v)
            z[:, d] = np.where(a[:, d], 0.0, _neglog(np.where(a[:, d], 0.0, v)))
        elif n == "log_q0_mcp":
            if (v > 0).any() or (v == np.inf).any():
                raise ValueError(f"{n} must be ≤ 0 (NaN: no MCP yet)")
            a[:, d] = ~np.isfinite(v)
            z[:, d] = np.where(a[:, d], 0.0, _neglog(np.where(a[:, d], 0.0, v)))
        elif n == "has_history":
            if np.isnan(v).any() or not np.isin(v, (0.0, 1.0)).all():
                raise ValueError("has_history must be 0/1")
            a[:, d] = v == 0
        elif n == "t_since_misfit_s":
            if (v < 0).any() or (v == np.inf).any():
                raise ValueError(f"{n} must be ≥ 0 s (NaN: no rejection yet)")
            a[:, d] = np.isnan(v)
            z[:, d] = np.where(a[:, d], 0.0, np.log1p(np.where(a[:, d], 0.0, v)))
        elif n == "rejections_recent":
            if np.isnan(v).any() or (v < 0).any() or not np.all(v == np.round(v)):
                raise ValueError(f"{n} must be counts ≥ 0")
            a[:, d] = v == 0
            z[:, d] = np.log(np.where(a[:, d], 1.0, v))
        elif n == "dist_airport_m":
            if not np.isfinite(v).all() or (v < 0).any():
                raise ValueError(f"{n} must be finite and ≥ 0")
            z[:, d] = np.log1p(v / 1000.0)
        elif n == "alt_agl_m":
            if not np.isfinite(v).all():
                raise ValueError(f"{n} must be finite")
            z[:, d] = v / 1000.0
    continuous = np.array([n not in _BINARY for n in names])
    return z, a, continuous


@dataclass(frozen=True)
class FeatureMatrix:
    """Transformed features of R reports grouped into L flights (rows flight by flight, in time order).

    Attributes
    ----------
    z : (R, D) float
        Transformed values (0 at the bound).
    bound : (R, D) bool
        a_d.
    lengths : (L,) int64
        Reports per flight (≥ 1); rows ``offsets[l] : offsets[l] + lengths[l]`` are flight l.
    names : tuple of str
    continuous : (D,) bool
    order : (R,) int64 or None
        Row of the source records of each row (None when built directly).
    flight_ids : tuple or None
        Flight of each sequence.
    """

    z: np.ndarray
    bound: np.ndarray
    lengths: np.ndarray
    names: tuple
    continuous: np.ndarray
    order: np.ndarray | None = None
    flight_ids: tuple | None = None

    def __post_init__(self):
        z, a = np.asarray(self.z, float), np.asarray(self.bound, bool)
        L = np.asarray(self.lengths, np.int64)
        if z.ndim != 2 or a.shape != z.shape:
            raise ValueError(f"z and bound must be (R, D) arrays of one shape, got {z.shape} and {a.shape}")
        if np.asarray(self.continuous).shape != (z.shape[1],) or len(self.names) != z.shape[1]:
            raise ValueError(f"names / continuous must have D = {z.shape[1]} entries")
        if L.ndim != 1 or L.size == 0 or L.min() < 1 or L.sum() != z.shape[0]:
            raise ValueError(f"lengths must be ≥ 1 and sum to R = {z.shape[0]}")
        if not np.isfinite(z).all():
            raise ValueError("features must be finite (NaN or inf in z)")
        object.__setattr__(self, "z", z)
        object.__setattr__(self, "bound", a)
        object.__setattr__(self, "lengths", L)
        object.__setattr__(self, "continuous", np.asarray(self.continuous, bool))
        object.__setattr__(self, "names", tuple(self.names))

    @property
    def n_reports(self) -> int:
        return int(self.z.shape[0])

    @property
    def offsets(self) -> np.ndarray:
        return np.r_[0, np.cumsum(self.lengths)[:-1]]

    def sequence_index(self) -> np.ndarray:
        """(R,) flight index of each row."""
        return np.repeat(np.arange(self.lengths.size), self.lengths)


def feature_matrix(records: pd.DataFrame, names=FEATURES) -> FeatureMatrix:
    """Sort records by (flight_id, t) and transform them (:func:`transform_features`)."""
    if not isinstance(records, pd.DataFrame):
        raise ValueError(f"records must be a DataFrame (record_features), got {type(records).__name__}")
    for c in ("flight_id", "t"):
        if c not in records.columns:
            raise ValueError(f"records lack the column {c!r}")
    if len(records) == 0:
        raise ValueError("no records")
    fid = records["flight_id"].astype(str).to_numpy()
    t = records["t"].to_numpy(float)
    if np.isnan(t).any():
        raise ValueError("records hold NaN times")
    order = np.lexsort((t, fid))
    fo = fid[order]
    starts = np.flatnonzero(np.r_[True, fo[1:] != fo[:-1]])
    lengths = np.diff(np.r_[starts, len(fo)])
    z, a, cont = transform_features(records.iloc[order].reset_index(drop=True), names)
    return FeatureMatrix(z, a, lengths, tuple(names), cont, order.astype(np.int64), tuple(fo[starts]))


# ====================================================================== emissions
@dataclass(frozen=True)
class EmissionParams:
    """Class-conditional emission parameters (module docstring), S = 2 classes, K components, D features.

    Attributes
    ----------
    log_weights : (S, K)
        log w_ik (rows log-sum to 0).
    mean, sd : (S, K, D)
        μ_ikd, σ_ikd > 0 of the transformed feature z_d.
    p_bound : (S, K, D)
        ρ_ikd ∈ (0, 1) = p(a_d = 1 | component).
    """

    log_weights: np.ndarray
    mean: np.ndarray
    sd: np.ndarray
    p_bound: np.ndarray

    def __post_init__(self):
        lw, mu, sd, rho = (np.asarray(v, float) for v in (self.log_weights, self.mean, self.sd, self.p_bound))
        if lw.ndim != 2 or mu.ndim != 3 or mu.shape[:2] != lw.shape or sd.shape != mu.shape or rho.shape != mu.shape:
            raise ValueError(f"inconsistent emission shapes {lw.shape}, {mu.shape}, {sd.shape}, {rho.shape}")
        if not (np.isfinite(mu).all() and np.all(sd > 0) and np.isfinite(sd).all()):
            raise ValueError("emission means must be finite and sds finite and > 0")
        if not (np.all(rho > 0) and np.all(rho < 1)):
            raise ValueError("p_bound must lie in (0, 1)")
        if not np.allclose(np.logaddexp.reduce(lw, axis=1), 0.0, atol=1e-8):
            raise ValueError("mixture weights must sum to 1 per class")
        for f, v in zip(("log_weights", "mean", "sd", "p_bound"), (lw, mu, sd, rho)):
            object.__setattr__(self, f, v)


def emission_log_likelihood(params: EmissionParams, z, bound, continuous) -> np.ndarray:
    """log e_i(y_r) for every report and class (module docstring), vectorised.

    Parameters
    ----------
    params : EmissionParams
    z : (R, D); bound : (R, D) bool; continuous : (D,) bool

    Returns
    -------
    (R, S) float
    """
    z = np.asarray(z, float)
    a = np.asarray(bound, bool)
    c = np.asarray(continuous, bool)
    if z.ndim != 2 or a.shape != z.shape or c.shape != (z.shape[1],) or params.mean.shape[2] != z.shape[1]:
        raise ValueError(f"features {z.shape} / bound {a.shape} / continuous {c.shape} do not match "
                         f"D = {params.mean.shape[2]}")
    mu, sd, rho = params.mean[None], params.sd[None], params.p_bound[None]  # (1, S, K, D)
    zz, aa = z[:, None, None, :], a[:, None, None, :]
    log_norm = -0.5 * ((zz - mu) / sd) ** 2 - np.log(sd) - 0.5 * np.log(2 * np.pi)
    per = np.where(aa, np.log(rho), np.log1p(-rho) + np.where(c, log_norm, 0.0))  # (R, S, K, D)
    comp = per.sum(axis=-1) + params.log_weights[None]  # (R, S, K)
    return np.logaddexp.reduce(comp, axis=-1)


# ====================================================================== filter
def _checked_log_emission(log_emission) -> np.ndarray:
    """log e (R, S) as floats, checked: no NaN or +inf, no report impossible under every class."""
    le = np.asarray(log_emission, float)
    if le.ndim != 2:
        raise ValueError(f"log_emission must be (R, S), got shape {le.shape}")
    if np.isnan(le).any() or (le == np.inf).any():
        raise ValueError("log_emission holds NaN or +inf")
    if not np.isfinite(le.max(axis=1, initial=-np.inf)).all():
        raise ValueError("a report is impossible under every class (log e = −inf for all)")
    return le


def scaled_emission(log_emission) -> np.ndarray:
    """exp(log e − max_i log e) per report: the log-sum-exp shift (R, S) → values in [0, 1], max 1.

    Raises
    ------
    ValueError
        NaN, +inf, or a report whose every class has log e = −inf.
    """
    le = _checked_log_emission(log_emission)
    return np.exp(le - le.max(axis=1, keepdims=True))


def _check_chain(startprob, transmat, S):
    pi0 = np.asarray(startprob, float)
    P = np.asarray(transmat, float)
    if pi0.shape != (S,) or P.shape != (S, S):
        raise ValueError(f"startprob {pi0.shape} / transmat {P.shape} do not match S = {S}")
    if (pi0 < 0).any() or (P < 0).any() or not np.allclose(pi0.sum(), 1) or not np.allclose(P.sum(axis=1), 1):
        raise ValueError("startprob and the rows of transmat must be probability vectors")
    return pi0, P


def behavior_filter(startprob, transmat, log_emission, lengths) -> np.ndarray:
    """Filtered P(b_t = i | y_1..y_t) for every report of many flights (scaled forward algorithm).

    An adapter of the forward-filter kernel :func:`hier_intent.inference.hmm.forward_filter`: the
    concatenated reports are laid out as ragged flights (L, T, S) and filtered in one call
    (α̂_t = (α̂_{t−1} P) ⊙ e(y_t) / c_t, emissions scaled by their maximum per report).

    Parameters
    ----------
    startprob : (S,)
        π0.
    transmat : (S, S)
        P[i, j] = p(b_t = j | b_{t−1} = i).
    log_emission : (R, S)
        log e_i(y_r), rows flight by flight in time order.
    lengths : (L,) int
        Reports per flight (sum R).

    Returns
    -------
    (R, S)
        Rows sum to 1.
    """
    le = _checked_log_emission(log_emission)
    R, S = le.shape
    pi0, P = _check_chain(startprob, transmat, S)
    L = np.asarray(lengths, np.int64)
    if L.ndim != 1 or L.size == 0 or L.min() < 1 or L.sum() != R:
        raise ValueError(f"lengths must be ≥ 1 and sum to R = {R}")
    mask = np.arange(int(L.max()))[None, :] < L[:, None]
    padded = np.zeros(mask.shape + (S,))
    padded[mask] = le  # row-major fill = the concatenation order
    filtered, log_ev = forward_filter(pi0, P, padded, L)
    if not np.isfinite(log_ev.sum(axis=1)).all():  # only with a zero in π0 or P that blocks every path
        raise ValueError("a flight is impossible under the behavior chain (a zero in π0 or P blocks it)")
    return filtered[mask]  # (R, S) in the concatenation order


def behavior_filter_step(belief, transmat, log_emission):
    """One report of N aircraft: P(b_t | y_1..y_t) from P(b_{t−1} | y_1..y_{t−1}) (eq. 5.5 on b).

    Parameters
    ----------
    belief : (N, S) or (S,)
        The previous posterior; start a track with π0 and ``transmat=None``.
    transmat : (S, S) or None
    log_emission : (N, S) or (S,)

    Returns
    -------
    posterior : same shape as ``belief``
    """
    le = np.atleast_2d(np.asarray(log_emission, float))
    post, _ = forward_filter_step(belief, transmat, scaled_emission(le).reshape(np.shape(belief)))
    return post
