"""Pyro-fitted behavior classifier (issue 9, item 4) and its ROC comparison with the thesis threshold.

Behavior b_t ∈ {0 non-complying, 1 complying} is a hidden sticky two-state Markov chain over a
flight's reports; its emissions are the classifier features of :mod:`hier_intent.inference.behavior_hmm`
(log Q1 of the best reachable / any next state, history, rejections, time since the last misfit,
log Q0 of the last MCP, distance, altitude). Generative model (MAP-fitted)::

    π0 ~ Dir(1, 1);  P_ii ~ Beta(a_stay, b_stay), P_ij = 1 − P_ii (j ≠ i)
    w_i ~ Dir(a_w 1_K);  μ_ikd ~ N(0, s_μ²);  σ_ikd = σ_min + s_ikd, s_ikd ~ LogNormal(0, 1)
    ρ_ikd ~ Beta(2, 2)
    b_1..b_T ~ Markov(π0, P);  y_t | b_t = i ~ e_i (mixture of K censored-Gaussian products)

on standardised transformed features (z − loc) / scale (loc, scale over the training reports).
The chain is summed out exactly with ``pyro.distributions.DiscreteHMM`` (emission log-densities
enter as a ``pyro.distributions.Unit`` observation); the first report is a ``pyro.factor``, since
``DiscreteHMM`` applies one transition before its first observation (the
:mod:`hier_intent.learning.pyro_hmm` convention). Flights are right-padded in groups of similar length;
padded steps have log e = 0 for both classes, which leaves the likelihood unchanged (Σ_j P_ij = 1).
MAP = ``AutoDelta`` guide + ``Trace_ELBO``, optimised by L-BFGS (or Adam): the maximiser that EM
converges to, with the priors as regularisers (σ_min keeps a component from collapsing on a
repeated value).

Semi-supervised: reports with a known label have b_t clamped (log e of the other class = −∞);
with every report labelled the fit is supervised. Label switching (unlabelled fit), fixed after
the fit, deterministically: with ``init="threshold"`` (default; the unlabelled reports start
from alg. 3's decision) "complying" is the class whose emission log-likelihood ratio is higher on
the reports alg. 3 called complying; with ``init="median"`` it is the class whose emissions put
the higher expected standardised log-Q1 feature (``log_q1_best``, else ``log_q1_all``).

Randomness: the initial component means are rows drawn with ``np.random.default_rng(seed)``
(``seed`` required, an int or a Generator); the MAP fit draws nothing. Pyro's parameter store is
used inside a private scope.

:func:`behavior_classifier_comparison` scores both classifiers on every report of every test
flight, positives = reports of complying flights (:func:`hier_intent.learning.experiments.evaluation.flight_labels`),
the threshold classifier exactly as :func:`hier_intent.learning.experiments.evaluation.classifier_metrics` (ROC over
p_cl_min × τ_cl, TPR at FPR ≤ 0.05 by :func:`hier_intent.learning.experiments.evaluation.tpr_at_fpr`), the Pyro one by
sweeping a threshold on P(complying). :func:`trajair_behavior_comparison` does the same on a
TrajAir split with the derived labels of :func:`hier_intent.learning.experiments.trajair.track_labels`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyro
import pyro.distributions as dist
import torch
from pyro.infer import SVI, Trace_ELBO
from pyro.infer.autoguide import AutoDelta, init_to_value
from sklearn.base import BaseEstimator
from threadpoolctl import threadpool_limits

from hier_intent.inference.behavior_hmm import (FEATURES, MODEL_FEATURES, EmissionParams, FeatureMatrix, behavior_filter,
                                    emission_log_likelihood, feature_matrix, record_features)
from hier_intent.learning.pyro_hmm import lbfgs_map, torch_threads

__all__ = ["PyroBehaviorClassifier", "BEHAVIOR_CLASSIFIER_FORMAT", "BEHAVIOR_CLASSIFIER_VERSION",
           "record_behavior_features", "behavior_classifier_comparison", "trajair_behavior_comparison",
           "roc_points", "plot_roc_comparison", "FEATURES", "MODEL_FEATURES"]

BEHAVIOR_CLASSIFIER_FORMAT = "hier-intent-behavior-classifier"
BEHAVIOR_CLASSIFIER_VERSION = 1
_DTYPES = {"float64": torch.float64, "float32": torch.float32}
#: Padded (sequences × steps) elements per DiscreteHMM group (bounds padding waste and memory).
_GROUP_ELEMENTS = 1 << 18


def _seed_int(seed) -> int:
    if isinstance(seed, np.random.Generator):
        return int(seed.integers(0, 2**63 - 1))
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return int(seed)
    raise ValueError("seed must be an int or a numpy.random.Generator (no default)")


def _groups(lengths: np.ndarray):
    """Sequences sorted by length, cut into groups of ≤ _GROUP_ELEMENTS padded elements.

    Returns a list of (sequence indices, T_group)."""
    order = np.argsort(-lengths, kind="stable")
    out, cur = [], []
    for i in order:
        T = int(lengths[cur[0]]) if cur else int(lengths[i])
        if cur and (len(cur) + 1) * T > _GROUP_ELEMENTS:
            out.append((np.array(cur), int(lengths[cur[0]])))
            cur = []
        cur.append(int(i))
    if cur:
        out.append((np.array(cur), int(lengths[cur[0]])))
    return out


def _labels_per_row(y, X, fm: FeatureMatrix) -> np.ndarray:
    """y → (R,) int8 in FeatureMatrix row order: 1 complying, 0 not, −1 unknown."""
    if y is None:
        return np.full(fm.n_reports, -1, np.int8)
    if isinstance(y, pd.DataFrame):
        if "positive" not in y.columns:
            raise ValueError("a labels DataFrame needs a 'positive' column indexed by flight_id")
        y = y["positive"]
    if isinstance(y, pd.Series):
        if fm.flight_ids is None:
            raise ValueError("per-flight labels need records with flight ids")
        lab = y.copy()
        lab.index = lab.index.astype(str)
        lab = lab.reindex([str(f) for f in fm.flight_ids])
        known = lab.notna().to_numpy()
        v = np.full(len(lab), -1, np.int8)
        v[known] = lab[known].astype(bool).to_numpy()
        return np.repeat(v, fm.lengths)
    a = np.asarray(y)
    if a.shape != (fm.n_reports,):
        raise ValueError(f"labels must have one entry per report ({fm.n_reports}), got shape {a.shape}")
    a = a.astype(float)
    if np.isnan(a).any() or not np.isin(a, (-1.0, 0.0, 1.0)).all():
        raise ValueError("per-report labels must be 1 (complying), 0 (non-complying) or −1 (unknown)")
    a = a.astype(np.int8)
    return a[fm.order] if fm.order is not None else a


class PyroBehaviorClassifier(BaseEstimator):
    """Sticky two-state behavior HMM with censored-Gaussian-mixture emissions, fitted with Pyro.

    Parameters
    ----------
    seed : int or numpy.random.Generator
        Seed of the initial component means (required, no default).
    features : tuple of str
        Features (:data:`hier_intent.inference.behavior_hmm.FEATURES`); must contain ``log_q1_best`` or
        ``log_q1_all`` for an unlabelled fit (label switching rule).
    n_components : int
        K, mixture components per class.
    n_steps : int
        L-BFGS iterations (or Adam steps).
    optimizer : "lbfgs" or "adam"
    lr : float
        Adam learning rate (L-BFGS uses a strong-Wolfe line search, lr 1).
    stay_prior : (float, float)
        Beta(a_stay, b_stay) on P_ii (default (20, 1): mean 0.95, a weak pull to stickiness).
    weight_prior : float
        a_w, Dirichlet concentration of the mixture weights.
    mean_prior_sd : float
        s_μ (standardised units).
    sd_floor : float
        σ_min (standardised units).
    switch_prob : float, optional
        Fix P_ij = switch_prob (i ≠ j) instead of fitting P: a small value (1e-4) makes the two
        classes explain whole flights rather than phases within a flight.
    init : "threshold" or "median"
        Initial classes of the unlabelled reports: ``"threshold"`` — alg. 3's decision at
        p_cl_min = ``init_p_cl_min`` with τ_cl = 0 and alg. 4's no-history rule, from the features
        (complying where ℓ_r ≥ log p_cl_min and, if ``has_history`` is a feature, h = 1); the
        EM-like fit then refines the thesis classifier's split. ``"median"`` — complying where
        the Q1 feature is above its median.
    init_p_cl_min : float
    dtype : "float64" or "float32"
    num_threads : int or None
        torch threads during the fit (1; None: unchanged).

    Attributes
    ----------
    startprob_ : (2,)
    transmat_ : (2, 2)
        P[i, j] = p(b_t = j | b_{t−1} = i); index 1 = complying.
    emission_ : EmissionParams
        On standardised features.
    feature_loc_, feature_scale_ : (D,)
        Standardisation of the transformed features.
    continuous_ : (D,) bool
    feature_names_ : tuple of str
    swapped_ : bool
        The classes were swapped by the label-switching rule.
    labelled_share_ : float
        Share of training reports with a clamped label.
    loss_history_ : (n,) float
        −(log joint) per optimiser evaluation.
    log_likelihood_ : float
        log p(Y | θ̂) of the training data (chain summed out; clamps applied).
    n_reports_, n_sequences_ : int
    """

    def __init__(self, seed, features=FEATURES, n_components: int = 2, n_steps: int = 100,
                 optimizer: str = "lbfgs", lr: float = 0.05, stay_prior=(20.0, 1.0), weight_prior: float = 2.0,
                 mean_prior_sd: float = 3.0, sd_floor: float = 0.05, switch_prob: float | None = None,
                 init: str = "threshold", init_p_cl_min: float = 1e-4, dtype: str = "float64",
                 num_threads: int | None = 1):
        self.seed = seed
        self.features = features
        self.n_components = n_components
        self.n_steps = n_steps
        self.optimizer = optimizer
        self.lr = lr
        self.stay_prior = stay_prior
        self.weight_prior = weight_prior
        self.mean_prior_sd = mean_prior_sd
        self.sd_floor = sd_floor
        self.switch_prob = switch_prob
        self.init = init
        self.init_p_cl_min = init_p_cl_min
        self.dtype = dtype
        self.num_threads = num_threads

    # ------------------------------------------------------------------ input
    def _check_params(self):
        if int(self.n_components) < 1:
            raise ValueError(f"n_components must be ≥ 1, got {self.n_components}")
        if int(self.n_steps) < 1:
            raise ValueError(f"n_steps must be ≥ 1, got {self.n_steps}")
        if self.optimizer not in ("lbfgs", "adam"):
            raise ValueError(f'optimizer must be "lbfgs" or "adam", got {self.optimizer!r}')
        if self.dtype not in _DTYPES:
            raise ValueError(f"dtype must be one of {sorted(_DTYPES)}, got {self.dtype!r}")
        a, b = (float(v) for v in self.stay_prior)
        if not (a > 0 and b > 0 and self.weight_prior > 0 and self.mean_prior_sd > 0 and self.sd_floor > 0):
            raise ValueError("stay_prior, weight_prior, mean_prior_sd and sd_floor must be > 0")
        if self.init not in ("threshold", "median"):
            raise ValueError(f'init must be "threshold" or "median", got {self.init!r}')
        if not 0.0 < float(self.init_p_cl_min) <= 1.0:
            raise ValueError(f"init_p_cl_min must lie in (0, 1], got {self.init_p_cl_min}")
        if self.switch_prob is not None and not (0.0 < float(self.switch_prob) < 1.0):
            raise ValueError(f"switch_prob must lie in (0, 1), got {self.switch_prob}")

    def _matrix(self, X, names=None) -> FeatureMatrix:
        names = tuple(self.features) if names is None else tuple(names)
        if isinstance(X, FeatureMatrix):
            if X.names != names:
                raise ValueError(f"feature matrix has features {X.names}, the classifier uses {names}")
            return X
        if isinstance(X, pd.DataFrame):
            return feature_matrix(X, names)
        raise ValueError(f"X must be a records DataFrame (record_features) or a FeatureMatrix, got {type(X).__name__}")

    def _standardise(self, fm: FeatureMatrix) -> np.ndarray:
        return np.where(fm.bound, 0.0, (fm.z - self.feature_loc_) / self.feature_scale_)

    # ------------------------------------------------------------------ init
    def _init_values(self, zs, a, cont, lab, rng):
        S, K, D = 2, int(self.n_components), zs.shape[1]
        q = [n for n in ("log_q1_best", "log_q1_all") if n in self.feature_names_]
        r = lab.astype(int).copy()
        unk = r < 0
        if unk.any():  # unknown rows: alg. 3's decision, or the median split of the Q1 feature
            if q and self.init == "threshold":
                d = self.feature_names_.index(q[0])
                z_raw = zs[:, d] * self.feature_scale_[d] + self.feature_loc_[d]  # −log(1 − ℓ)
                comp = ~a[:, d] & (z_raw >= -np.log1p(-np.log(float(self.init_p_cl_min))))  # ℓ ≥ log p_cl_min
                if "has_history" in self.feature_names_:
                    comp &= ~a[:, self.feature_names_.index("has_history")]  # alg. 4: no history → not complying
                r[unk] = comp[unk].astype(int)
            elif q:
                d = self.feature_names_.index(q[0])
                score = np.where(a[:, d], -np.inf, zs[:, d])
                r[unk] = (score[unk] > np.median(score[unk])).astype(int)
            else:
                r[unk] = rng.integers(0, 2, int(unk.sum()))
        mean = np.zeros((S, K, D))
        sd = np.ones((S, K, D))
        rho = np.full((S, K, D), 0.5)
        for i in range(S):
            rows = np.flatnonzero(r == i)
            if rows.size == 0:
                rows = np.arange(zs.shape[0])
            ai, zi = a[rows], zs[rows]
            rho[i] = ((ai.sum(axis=0) + 1.0) / (rows.size + 2.0))[None, :]
            cnt = np.maximum((~ai).sum(axis=0), 1)
            m = np.where(ai, 0.0, zi).sum(axis=0) / cnt
            v = np.where(ai, 0.0, (zi - m) ** 2).sum(axis=0) / cnt
            sd[i] = np.maximum(np.sqrt(v), 2 * self.sd_floor)[None, :] - self.sd_floor
            pick = rng.choice(rows, size=K, replace=rows.size < K)
            mean[i] = np.where(a[pick], m[None, :], zs[pick]) if K > 1 else m[None, :]
        return {"start": np.full(S, 0.5), "stay": np.full(S, 0.99), "weights": np.full((S, K), 1.0 / K),
                "mean": mean, "sd": sd, "p_bound": rho, "classes": r}

    # ------------------------------------------------------------------ model
    def _model_fn(self, zs, a, cont, lab, lengths):
        dt = _DTYPES[self.dtype]
        S, K, D = 2, int(self.n_components), zs.shape[1]
        z_t = torch.as_tensor(zs, dtype=dt)
        a_t = torch.as_tensor(a)
        cont_t = torch.as_tensor(cont)
        offsets = np.r_[0, np.cumsum(lengths)[:-1]]
        groups = []
        for seqs, T in _groups(lengths):
            Lg = lengths[seqs]
            mask = np.arange(T)[None, :] < Lg[:, None]
            rows = (offsets[seqs][:, None] + np.arange(T)[None, :])[mask]
            ii, jj = np.nonzero(mask)
            clamp = np.zeros((len(seqs), T, S))
            lr_ = lab[rows]
            known = lr_ >= 0
            for s in range(S):  # −inf for the class a known label excludes
                clamp[ii[known], jj[known], s] = np.where(lr_[known] == s, 0.0, -np.inf)
            groups.append((torch.as_tensor(rows), torch.as_tensor(ii), torch.as_tensor(jj), len(seqs), T,
                           torch.as_tensor(clamp, dtype=dt)))
        a_stay, b_stay = (float(v) for v in self.stay_prior)
        one = lambda *shape: torch.ones(shape, dtype=dt)  # noqa: E731
        sd_floor = float(self.sd_floor)
        fixed = None if self.switch_prob is None else float(self.switch_prob)

        def model():
            start = pyro.sample("start", dist.Dirichlet(one(S)))
            if fixed is None:
                stay = pyro.sample("stay", dist.Beta(a_stay * one(S), b_stay * one(S)).to_event(1))
            else:
                stay = (1.0 - fixed) * one(S)
            if K > 1:
                weights = pyro.sample("weights", dist.Dirichlet(float(self.weight_prior) * one(S, K)).to_event(1))
                logw = torch.log(weights)
            else:
                logw = torch.zeros((S, 1), dtype=dt)
            mean = pyro.sample("mean", dist.Normal(0.0 * one(S, K, D), float(self.mean_prior_sd)).to_event(3))
            sd = sd_floor + pyro.sample("sd", dist.LogNormal(0.0 * one(S, K, D), 1.0).to_event(3))
            rho = pyro.sample("p_bound", dist.Beta(2.0 * one(S, K, D), 2.0 * one(S, K, D)).to_event(3))
            log_P = torch.log(torch.stack([torch.stack([stay[0], 1 - stay[0]]),
                                           torch.stack([1 - stay[1], stay[1]])]))
            E = _emission_torch(z_t, a_t, cont_t, logw, mean, sd, rho)  # (R, S)
            for g, (rows, ii, jj, n, T, clamp) in enumerate(groups):
                Eg = torch.zeros((n, T, S), dtype=dt).index_put((ii, jj), E[rows]) + clamp
                first = torch.log(start) + Eg[:, 0]  # log π0_i + log e_i(y_1)
                with pyro.plate(f"seq_{g}", n, dim=-1):
                    pyro.factor(f"y1_{g}", torch.logsumexp(first, dim=-1))  # log p(y_1)
                    if T > 1:  # log p(y_2..y_T | y_1), the chain summed out exactly (padding: log e = 0)
                        pyro.sample(f"y_{g}", dist.DiscreteHMM(first, log_P, dist.Unit(Eg[:, 1:])),
                                    obs=torch.zeros((n, T - 1, 0), dtype=dt))

        return model

    # ------------------------------------------------------------------ fit
    def fit(self, X, y=None):
        """Fit by MAP (module docstring).

        Parameters
        ----------
        X : DataFrame or FeatureMatrix
            Records of :func:`hier_intent.inference.behavior_hmm.record_features` (or transformed features).
        y : optional
            Labels for a semi-supervised fit: per report (R,) in X's row order with 1 / 0 / −1
            (unknown), or per flight — a Series of bool indexed by flight_id, or a DataFrame with a
            ``positive`` column (:func:`hier_intent.learning.experiments.evaluation.flight_labels`); flights absent from it
            are unlabelled. None: unlabelled.

        Returns
        -------
        self
        """
        self._check_params()
        rng = np.random.default_rng(_seed_int(self.seed))
        fm = self._matrix(X)
        lab = _labels_per_row(y, X, fm)
        self.feature_names_ = fm.names
        self.continuous_ = fm.continuous.copy()
        if not (lab >= 0).any() and not {"log_q1_best", "log_q1_all"} & set(fm.names):
            raise ValueError("an unlabelled fit needs log_q1_best or log_q1_all among the features "
                             "(the label-switching rule)")
        z, a = fm.z, fm.bound
        cnt = (~a).sum(axis=0)
        loc = np.where(cnt > 0, np.where(a, 0.0, z).sum(axis=0) / np.maximum(cnt, 1), 0.0)
        var = np.where(a, 0.0, (z - loc) ** 2).sum(axis=0) / np.maximum(cnt, 1)
        self.feature_loc_ = np.where(fm.continuous, loc, 0.0)
        self.feature_scale_ = np.where(fm.continuous & (var > 0), np.sqrt(var), 1.0)
        zs = self._standardise(fm)
        init = self._init_values(zs, a, fm.continuous, lab, rng)
        model = self._model_fn(zs, a, fm.continuous, lab, fm.lengths)
        dt = _DTYPES[self.dtype]
        init_t = {k: torch.as_tensor(v, dtype=dt) for k, v in init.items()
                  if k != "classes" and (k != "weights" or int(self.n_components) > 1)
                  and (k != "stay" or self.switch_prob is None)}
        losses = []
        with torch_threads(self.num_threads), pyro.get_param_store().scope():
            guide = AutoDelta(model, init_loc_fn=init_to_value(values=init_t))
            n = int(self.n_steps)
            if self.optimizer == "adam":
                svi = SVI(model, guide, pyro.optim.ClippedAdam({"lr": float(self.lr)}), Trace_ELBO())
                for _ in range(n):
                    losses.append(svi.step())
            else:
                losses += lbfgs_map(model, guide, n, max_eval=int(1.25 * n) + 1, tolerance_grad=1e-7,
                                    tolerance_change=1e-10)
            with torch.no_grad():
                est = {k: v.detach().to(torch.float64).numpy() for k, v in guide.median().items()}
        if not np.isfinite(losses[-1]):
            raise ValueError("the fit diverged (non-finite loss); try optimizer='adam' or more sd_floor")
        K = int(self.n_components)
        logw = np.log(est["weights"]) if K > 1 else np.zeros((2, 1))
        logw = logw - np.logaddexp.reduce(logw, axis=1, keepdims=True)
        em = EmissionParams(logw, est["mean"], self.sd_floor + est["sd"],
                            np.clip(est["p_bound"], np.nextafter(0, 1), np.nextafter(1, 0)))
        start = est["start"] / est["start"].sum()
        s = est["stay"] if self.switch_prob is None else np.full(2, 1.0 - float(self.switch_prob))
        P = np.array([[s[0], 1 - s[0]], [1 - s[1], s[1]]])
        self.swapped_ = False
        if not (lab >= 0).any() and self.init == "threshold":
            # complying = the class whose emissions agree with alg. 3's initial split (mean log
            # likelihood ratio higher on the reports alg. 3 called complying)
            r0 = init["classes"]
            llr = np.diff(emission_log_likelihood(em, zs, a, fm.continuous), axis=1)[:, 0]
            if 0 < r0.sum() < r0.size and llr[r0 == 1].mean() < llr[r0 == 0].mean():
                perm = [1, 0]
                em = EmissionParams(em.log_weights[perm], em.mean[perm], em.sd[perm], em.p_bound[perm])
                start, P = start[perm], P[np.ix_(perm, perm)]
                self.swapped_ = True
        elif not (lab >= 0).any():
            q = next(n for n in ("log_q1_best", "log_q1_all") if n in fm.names)
            d = fm.names.index(q)
            zmin = float(zs[~a[:, d], d].min()) if (~a[:, d]).any() else 0.0
            w = np.exp(em.log_weights)
            score = (w * ((1 - em.p_bound[..., d]) * em.mean[..., d] + em.p_bound[..., d] * zmin)).sum(axis=1)
            if score[1] < score[0]:  # complying = the class with the higher Q1 likelihood
                perm = [1, 0]
                em = EmissionParams(em.log_weights[perm], em.mean[perm], em.sd[perm], em.p_bound[perm])
                start, P = start[perm], P[np.ix_(perm, perm)]
                self.swapped_ = True
        self.startprob_ = start
        self.transmat_ = P
        self.emission_ = em
        self.labelled_share_ = float((lab >= 0).mean())
        self.loss_history_ = np.asarray(losses, float)
        self.n_reports_ = fm.n_reports
        self.n_sequences_ = int(fm.lengths.size)
        le = emission_log_likelihood(em, zs, a, fm.continuous)
        le = le + np.where(lab[:, None] < 0, 0.0, np.where(np.arange(2)[None, :] == lab[:, None], 0.0, -np.inf))
        self.log_likelihood_ = _chain_loglik(self.startprob_, self.transmat_, le, fm.lengths)
        return self

    # ------------------------------------------------------------------ predict
    def _check_fitted(self):
        if not hasattr(self, "emission_"):
            raise ValueError("the classifier is not fitted: call fit or load first")

    def log_emission(self, X):
        """log e_i(y_r) (R, 2), rows in the FeatureMatrix order (flight by flight), and that FeatureMatrix."""
        self._check_fitted()
        fm = self._matrix(X, self.feature_names_)
        return emission_log_likelihood(self.emission_, self._standardise(fm), fm.bound, fm.continuous), fm

    def predict_proba(self, X) -> np.ndarray:
        """Filtered P(complying | reports so far) per report (the forward filter, causal).

        Parameters
        ----------
        X : DataFrame or FeatureMatrix

        Returns
        -------
        (R,) float in [0, 1]
            In X's row order (a DataFrame's rows; a FeatureMatrix's rows).
        """
        le, fm = self.log_emission(X)
        post = behavior_filter(self.startprob_, self.transmat_, le, fm.lengths)[:, 1]
        if fm.order is None:
            return post
        out = np.empty_like(post)
        out[fm.order] = post
        return out

    def predict(self, X, threshold: float = 0.5) -> np.ndarray:
        """1 (complying) where P(complying) ≥ threshold, else 0."""
        return (self.predict_proba(X) >= threshold).astype(np.int8)

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict:
        self._check_fitted()
        params = self.get_params()
        if isinstance(params["seed"], np.random.Generator):
            params["seed"] = None  # a Generator is not serialisable; the fit is stored
        params["features"] = list(params["features"])
        params["stay_prior"] = [float(v) for v in params["stay_prior"]]
        em = self.emission_
        return {"format": BEHAVIOR_CLASSIFIER_FORMAT, "version": BEHAVIOR_CLASSIFIER_VERSION, "params": params,
                "fitted": {"startprob": self.startprob_.tolist(), "transmat": self.transmat_.tolist(),
                           "log_weights": em.log_weights.tolist(), "mean": em.mean.tolist(), "sd": em.sd.tolist(),
                           "p_bound": em.p_bound.tolist(), "feature_loc": self.feature_loc_.tolist(),
                           "feature_scale": self.feature_scale_.tolist(), "continuous": self.continuous_.tolist(),
                           "feature_names": list(self.feature_names_), "swapped": bool(self.swapped_),
                           "labelled_share": self.labelled_share_, "log_likelihood": self.log_likelihood_,
                           "n_reports": self.n_reports_, "n_sequences": self.n_sequences_,
                           "loss_history": self.loss_history_.tolist()}}

    def save(self, path) -> Path:
        """Write the versioned JSON file (format ``hier-intent-behavior-classifier``, version 1)."""
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), allow_nan=True))
        return path

    @classmethod
    def from_dict(cls, d: dict) -> "PyroBehaviorClassifier":
        if not isinstance(d, dict) or d.get("format") != BEHAVIOR_CLASSIFIER_FORMAT:
            raise ValueError(f"not a {BEHAVIOR_CLASSIFIER_FORMAT} file")
        if d.get("version") != BEHAVIOR_CLASSIFIER_VERSION:
            raise ValueError(f"{BEHAVIOR_CLASSIFIER_FORMAT} version {d.get('version')!r} is not supported "
                             f"(this library reads version {BEHAVIOR_CLASSIFIER_VERSION})")
        try:
            p = dict(d["params"])
            p["features"] = tuple(p["features"])
            p["stay_prior"] = tuple(p["stay_prior"])
            f = d["fitted"]
            obj = cls(**p)
            obj.startprob_ = np.asarray(f["startprob"], float)
            obj.transmat_ = np.asarray(f["transmat"], float)
            obj.emission_ = EmissionParams(np.asarray(f["log_weights"]), np.asarray(f["mean"]),
                                           np.asarray(f["sd"]), np.asarray(f["p_bound"]))
            obj.feature_loc_ = np.asarray(f["feature_loc"], float)
            obj.feature_scale_ = np.asarray(f["feature_scale"], float)
            obj.continuous_ = np.asarray(f["continuous"], bool)
            obj.feature_names_ = tuple(f["feature_names"])
            obj.swapped_ = bool(f["swapped"])
            obj.labelled_share_ = float(f["labelled_share"])
            obj.log_likelihood_ = float(f["log_likelihood"])
            obj.n_reports_ = int(f["n_reports"])
            obj.n_sequences_ = int(f["n_sequences"])
            obj.loss_history_ = np.asarray(f["loss_history"], float)
        except (KeyError, TypeError) as e:
            raise ValueError(f"incomplete {BEHAVIOR_CLASSIFIER_FORMAT} file: {e}") from None
        D = len(obj.feature_names_)
        if obj.emission_.mean.shape[2] != D or obj.feature_loc_.shape != (D,) or obj.transmat_.shape != (2, 2):
            raise ValueError(f"inconsistent {BEHAVIOR_CLASSIFIER_FORMAT} file (shapes)")
        return obj

    @classmethod
    def load(cls, path) -> "PyroBehaviorClassifier":
        """Read a file written by :meth:`save` (ValueError on another format or version)."""
        try:
            d = json.loads(Path(path).read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not JSON ({e})") from None
        return cls.from_dict(d)


def _emission_torch(z, a, cont, logw, mean, sd, rho):
    """log e_i(y) in torch (same density as :func:`hier_intent.inference.behavior_hmm.emission_log_likelihood`),
    summed feature by feature to keep the intermediates (R, S, K)."""
    R, D = z.shape
    acc = logw[None].expand(R, *logw.shape)
    half_log_2pi = 0.5 * np.log(2 * np.pi)
    for d in range(D):
        zd = z[:, d][:, None, None]
        ad = a[:, d][:, None, None]
        term = torch.log1p(-rho[..., d])[None]
        if bool(cont[d]):
            term = term - 0.5 * ((zd - mean[..., d][None]) / sd[..., d][None]) ** 2 - torch.log(sd[..., d])[None] \
                - half_log_2pi
        acc = acc + torch.where(ad, torch.log(rho[..., d])[None], term)
    return torch.logsumexp(acc, dim=-1)


def _chain_loglik(startprob, transmat, log_emission, lengths) -> float:
    """log p(Y) under the chain (scaled forward pass with the emission shift added back)."""
    from hier_intent.inference.hmm import PaddedSequences, log_likelihood

    le = np.asarray(log_emission, float)
    m = le.max(axis=1)
    E = np.exp(le - m[:, None])
    R = le.shape[0]
    L = np.asarray(lengths, np.int64)
    T = int(L.max())
    obs = np.zeros((L.size, T), np.int64)
    mask = np.arange(T)[None, :] < L[:, None]
    obs[mask] = np.arange(R)
    return float(log_likelihood(startprob, transmat, E.T, PaddedSequences(obs, mask, L, R)).sum() + m.sum())


# ====================================================================== records
def _features_task(task):
    model, frame, config, window_s = task
    with threadpool_limits(limits=1):
        rec = record_features(model, frame, estimator_config=config, window_s=window_s)
    return rec, len(frame)


def record_behavior_features(model, reports: pd.DataFrame, *, config=None, n_jobs=1, window_s: float = 120.0,
                             progress: bool = False, desc: str = "features") -> pd.DataFrame:
    """:func:`hier_intent.inference.behavior_hmm.record_features` of every flight, in chunks over ``n_jobs``
    processes (the chunking of :func:`hier_intent.learning.experiments.evaluation.record_classification`).

    Parameters
    ----------
    model : NavigationModel
    reports : DataFrame
    config : EstimatorConfig, optional
        Default :func:`hier_intent.inference.extraction.estimator_config_for` of the reports.
    n_jobs : int
    window_s : float, s
    progress : bool

    Returns
    -------
    DataFrame
        :data:`hier_intent.inference.behavior_hmm.RECORD_COLUMNS`; ``attrs["n_reports"]`` counts the input.
    """
    from hier_intent.inference.extraction import estimator_config_for

    from .experiments.evaluation import flight_chunks, resolve_n_jobs, pool_map

    jobs = resolve_n_jobs(n_jobs)
    cfg = estimator_config_for(reports) if config is None else config
    reports = reports.assign(flight_id=reports["flight_id"].astype(str))
    by = dict(tuple(reports.groupby("flight_id", sort=False)))
    tasks = [(model, pd.concat([by[f] for f in ch], ignore_index=True), cfg, float(window_s))
             for ch in flight_chunks(reports, jobs)]
    res = pool_map(_features_task, tasks, jobs, desc, [len(t[1]) for t in tasks], progress)
    out = pd.concat([r[0] for r in res], ignore_index=True)
    out.attrs["n_reports"] = int(sum(r[1] for r in res))
    return out


# ====================================================================== comparison
def roc_points(score, positive) -> list[dict]:
    """ROC of "complying where score ≥ threshold" at every distinct threshold (plus the (0, 0) end).

    Returns
    -------
    list of dict
        ``threshold``, ``tpr``, ``fpr``, decreasing threshold (non-decreasing rates).
    """
    s = np.asarray(score, float)
    pos = np.asarray(positive, bool)
    if s.shape != pos.shape or s.ndim != 1:
        raise ValueError("score and positive must be 1-D of one length")
    if np.isnan(s).any():
        raise ValueError("scores hold NaN")
    n_pos, n_neg = int(pos.sum()), int((~pos).sum())
    if n_pos == 0 or n_neg == 0:
        raise ValueError(f"need both classes to score a ROC (positives {n_pos}, negatives {n_neg})")
    o = np.argsort(-s, kind="stable")
    so, po = s[o], pos[o]
    last = np.r_[so[1:] != so[:-1], True]  # the last row of each distinct threshold
    tp = np.cumsum(po)[last]
    fp = np.cumsum(~po)[last]
    out = [{"threshold": float("inf"), "tpr": 0.0, "fpr": 0.0}]
    out += [{"threshold": float(t), "tpr": float(a / n_pos), "fpr": float(b / n_neg)}
            for t, a, b in zip(so[last], tp, fp)]
    return out


def _thin(roc: list[dict], n: int = 400) -> list[dict]:
    """At most ~n points of a ROC for storage (the ends and the FPR ≤ 0.1 region kept denser)."""
    if len(roc) <= n:
        return roc
    f = np.array([r["fpr"] for r in roc])
    keep = set(np.unique(np.searchsorted(f, np.linspace(0, 1, n // 2), side="left").clip(0, len(roc) - 1)))
    keep |= set(np.unique(np.searchsorted(f, np.linspace(0, 0.1, n // 2), side="left").clip(0, len(roc) - 1)))
    keep |= {0, len(roc) - 1}
    return [roc[i] for i in sorted(keep)]


def _auc(roc: list[dict]) -> float:
    pts = sorted({(r["fpr"], r["tpr"]) for r in roc} | {(0.0, 0.0), (1.0, 1.0)})
    f, t = np.array(pts).T
    return float(np.sum(np.diff(f) * (t[1:] + t[:-1]) / 2))


def _labels(truth) -> pd.DataFrame:
    """Per-flight labels from a truth table (flight_labels) or a labels frame (``positive``)."""
    from .experiments.evaluation import flight_labels

    if isinstance(truth, pd.DataFrame) and "positive" in truth.columns and "behavior" not in truth.columns:
        lab = truth.copy()
        lab.index = lab.index.astype(str)
        return lab
    return flight_labels(truth)


def _label_share(labelled) -> float:
    """``labelled`` → share of training flights whose label is used (True 1, False 0, or a float)."""
    if isinstance(labelled, (bool, np.bool_)):
        return 1.0 if labelled else 0.0
    v = float(labelled)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"labelled must be a bool or a share in [0, 1], got {labelled}")
    return v


def _compare(records_train, records_test, labels_train, labels_test, *, rng, labelled, features,
             classifier_kwargs, settings, no_history_resets=None, max_fpr=0.05) -> dict:
    from .experiments.evaluation import EvaluationSettings, classifier_metrics, tpr_at_fpr

    settings = EvaluationSettings() if settings is None else settings
    clf = PyroBehaviorClassifier(seed=int(rng.integers(0, 2**31 - 1)), features=tuple(features),
                                 **(classifier_kwargs or {}))
    share = _label_share(labelled)
    y = None
    if share > 0:
        ids = np.unique(records_train["flight_id"].astype(str).to_numpy())
        known = [f for f in ids if f in labels_train.index]
        if share < 1:  # a random share of the training flights keeps its label (semi-supervised)
            known = sorted(rng.choice(np.asarray(known, dtype=object), size=max(1, int(round(share * len(known)))),
                                      replace=False).tolist())
        y = labels_train["positive"].reindex(known).astype(bool)
    clf.fit(records_train, y=y)
    p = clf.predict_proba(records_test)
    fid = records_test["flight_id"].astype(str)
    missing = sorted(set(fid) - set(labels_test.index))
    if missing:
        raise ValueError(f"test flights without labels: {', '.join(missing[:5])}")
    pos = labels_test["positive"].reindex(fid).to_numpy(bool)
    roc_p = roc_points(p, pos)
    cl = classifier_metrics(records_test, labels_test, settings, None, no_history_resets)
    by_tau = cl["tpr_at_fpr_0.05_by_tau"]
    roc_t = cl["roc"]
    return {
        "pyro": {"tpr_at_fpr_0.05": tpr_at_fpr(roc_p, max_fpr), "auc": _auc(roc_p), "features": list(features),
                 "labelled": _label_share(labelled), "labelled_report_share": clf.labelled_share_,
                 "n_components": int(clf.n_components),
                 "transmat": clf.transmat_.tolist(), "startprob": clf.startprob_.tolist(),
                 "swapped": bool(clf.swapped_), "train_log_likelihood": clf.log_likelihood_,
                 "n_iterations": int(len(clf.loss_history_)), "train_reports": clf.n_reports_},
        "threshold": {"tpr_at_fpr_0.05": cl["tpr_at_fpr_0.05"], "tpr_at_fpr_0.05_by_tau": by_tau,
                      "best_tpr_at_fpr_0.05": float(max(by_tau.values())),
                      "auc_by_tau": {k: _auc([r for r in roc_t if f"{r['tau_cl_s']:g}" == k]) for k in by_tau},
                      "chosen": cl["chosen"]},
        "roc": {"pyro": _thin(roc_p), "threshold": roc_t},
        "n_reports": int(len(records_test)), "n_positive": int(pos.sum()), "n_negative": int((~pos).sum()),
        "n_flights": int(fid.nunique()), "n_train_reports": int(len(records_train)),
        "scoring": "every report of every test flight; positives = reports of complying flights; "
                   f"TPR at FPR ≤ {max_fpr:g} (hier_intent.learning.experiments.evaluation.tpr_at_fpr); threshold: "
                   "hier_intent.learning.experiments.evaluation.classifier_metrics (p_cl_min sweep; headline τ_cl = 0)",
        "classifier": clf,
    }


def behavior_classifier_comparison(model, train_reports, train_truth, test_reports, test_truth, *, rng,
                                   labelled: bool = False, features=FEATURES, classifier_kwargs: dict | None = None,
                                   settings=None, config=None, n_jobs=1, progress: bool = False,
                                   return_records: bool = False) -> dict:
    """ROC comparison of the Pyro behavior classifier and the thesis threshold classifier (algs. 3–4).

    Both are fed by one pass of the classifier chain over each set
    (:func:`record_behavior_features`); the Pyro model is fitted on the training set (unlabelled,
    or with every training flight's label clamped when ``labelled``) and filters the test set;
    the threshold classifier needs no training beyond the navigation model.

    Parameters
    ----------
    model : NavigationModel
    train_reports, test_reports : DataFrame
        Canonical reports tables.
    train_truth, test_truth : DataFrame
        Truth tables (``behavior`` per flight, :func:`hier_intent.learning.experiments.evaluation.flight_labels`) or label
        frames indexed by flight_id with a ``positive`` column (e.g. TrajAir's
        :func:`hier_intent.learning.experiments.trajair.track_labels`). ``train_truth`` is only read when ``labelled``
        (may be None otherwise).
    rng : numpy.random.Generator
        Seeds the classifier's initialisation.
    labelled : bool or float
        Use the training labels: True every training flight's (b clamped on all its reports), a
        float f ∈ (0, 1) a random share f of the training flights (drawn with ``rng``; the others
        unlabelled: semi-supervised), False none (unlabelled fit).
    features : tuple of str
    classifier_kwargs : dict, optional
        More :class:`PyroBehaviorClassifier` hyperparameters.
    settings : EvaluationSettings, optional
        The threshold sweep (default ``EvaluationSettings()``: p_cl_min 1e-12…1, τ_cl 0/10/20 s);
        alg. 4's no-history rule as :func:`hier_intent.learning.experiments.evaluation.evaluate_dataset` applies it (the
        settings' override, else the model's record).
    config : EstimatorConfig, optional
        Estimator configuration of both sets (default: chosen from each set).
    n_jobs : int
    progress : bool
    return_records : bool
        Also return the records (``"records"``: {"train", "test"}) and the test P(complying).

    Returns
    -------
    dict
        ``pyro`` (``tpr_at_fpr_0.05``, ``auc``, fit summary), ``threshold`` (``tpr_at_fpr_0.05`` at
        τ_cl = 0 as :func:`hier_intent.learning.experiments.evaluation.classifier_metrics`, ``..._by_tau``,
        ``best_tpr_at_fpr_0.05`` over τ_cl, ``auc_by_tau``, ``chosen``), ``roc`` {"pyro": points
        (threshold on P(complying)), "threshold": the classifier_metrics sweep}, counts, and
        ``classifier`` (the fitted :class:`PyroBehaviorClassifier`; not JSON).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    if _label_share(labelled) > 0 and train_truth is None:
        raise ValueError("labelled=True needs train_truth")
    lab_test = _labels(test_truth)
    lab_train = _labels(train_truth) if _label_share(labelled) > 0 else None
    rec_tr = record_behavior_features(model, train_reports, config=config, n_jobs=n_jobs, progress=progress,
                                      desc="features (train)")
    rec_te = record_behavior_features(model, test_reports, config=config, n_jobs=n_jobs, progress=progress,
                                      desc="features (test)")
    from .experiments.evaluation import EvaluationSettings, history_rule

    settings = EvaluationSettings() if settings is None else settings
    out = _compare(rec_tr, rec_te, lab_train, lab_test, rng=rng, labelled=labelled, features=features,
                   classifier_kwargs=classifier_kwargs, settings=settings,
                   no_history_resets=history_rule(model, settings))
    if return_records:
        out["records"] = {"train": rec_tr, "test": rec_te}
        out["p_complying"] = out["classifier"].predict_proba(rec_te)
    return out


def trajair_behavior_comparison(data, *, rng, model=None, labelled: bool = False, features=FEATURES,
                                classifier_kwargs: dict | None = None, n_jobs=1, n_clusters="thesis",
                                progress: bool = False, return_records: bool = False) -> dict:
    """:func:`behavior_classifier_comparison` on a TrajAir split (train on ``data/train``, score on
    ``data/test``).

    Labels: :func:`hier_intent.learning.experiments.trajair.track_labels` — complying (positive) = airport operations
    (``pattern``, ``arrival``, ``departure``), non-complying = ``transit``; ``ground`` flights
    (never airborne) are left out of both sets, as ``hier-intent trajair`` scores its classifier.
    The estimator configuration is the training split's (:func:`hier_intent.inference.extraction.estimator_config_for`)
    for both splits, as in :func:`hier_intent.learning.experiments.trajair.run_trajair`.

    Parameters
    ----------
    data : path
        A TrajAir split directory with ``train/`` and ``test/``.
    rng : numpy.random.Generator
        Seeds the navigation-model learner (when ``model`` is None) and the classifier.
    model : NavigationModel, optional
        Default: learned on the training split (:class:`hier_intent.learning.navigation_learner.NavigationModelLearner`).
    labelled, features, classifier_kwargs, n_jobs, progress, return_records
        As :func:`behavior_classifier_comparison`.
    n_clusters
        The learner's clusters per kind.

    Returns
    -------
    dict
        As :func:`behavior_classifier_comparison`, plus ``labels`` (operation counts per split).
    """
    from hier_intent.airports import load_airport
    from hier_intent.inference.extraction import estimator_config_for

    from .experiments.trajair import read_split, track_labels

    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    airport = load_airport("KBTP")
    train, test = read_split(data, "train"), read_split(data, "test")
    lab_tr, lab_te = track_labels(train, airport), track_labels(test, airport)
    keep_tr = lab_tr.index[lab_tr["operation"] != "ground"]
    keep_te = lab_te.index[lab_te["operation"] != "ground"]
    cfg = estimator_config_for(train)
    if model is None:
        from .navigation_learner import NavigationModelLearner

        learner = NavigationModelLearner(airport, rng=int(rng.integers(0, 2**31 - 1)), n_clusters=n_clusters,
                                         n_jobs=n_jobs, progress=progress)
        learner.fit(train, description=f"TrajAir {data}/train")
        model = learner.model_
    tr = train[train["flight_id"].astype(str).isin(keep_tr)]
    te = test[test["flight_id"].astype(str).isin(keep_te)]
    out = behavior_classifier_comparison(model, tr, lab_tr.loc[keep_tr], te, lab_te.loc[keep_te], rng=rng,
                                         labelled=labelled, features=features,
                                         classifier_kwargs=classifier_kwargs, config=cfg, n_jobs=n_jobs,
                                         progress=progress, return_records=return_records)
    out["labels"] = {"train": {k: int(v) for k, v in lab_tr["operation"].value_counts().items()},
                     "test": {k: int(v) for k, v in lab_te["operation"].value_counts().items()},
                     "positive": ["pattern", "arrival", "departure"], "negative": ["transit"],
                     "excluded": ["ground"]}
    out["navigation_model"] = model
    return out


def plot_roc_comparison(results: dict, path, title: str = "") -> Path:
    """ROC figure: the Pyro classifier(s) and the threshold classifier per τ_cl, FPR 0.05 marked.

    Parameters
    ----------
    results : dict
        {legend label: :func:`behavior_classifier_comparison` result}; the threshold curves are
        drawn from the first.
    path : path of the PNG
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4))
    first = next(iter(results.values()))
    for ax, lim in zip(axes, (1.0, 0.2)):
        for tau in sorted({r["tau_cl_s"] for r in first["roc"]["threshold"]}):
            pts = sorted((r["fpr"], r["tpr"]) for r in first["roc"]["threshold"] if r["tau_cl_s"] == tau)
            f, t = np.array([(0.0, 0.0)] + pts).T
            ax.plot(f, t, "--", lw=1.2,
                    label=f"threshold, τ_cl {tau:g} s (TPR@0.05 "
                          f"{first['threshold']['tpr_at_fpr_0.05_by_tau'][f'{tau:g}']:.2f})")
        for name, res in results.items():
            f = np.array([r["fpr"] for r in res["roc"]["pyro"]])
            t = np.array([r["tpr"] for r in res["roc"]["pyro"]])
            ax.plot(f, t, lw=1.8, label=f"{name} (TPR@0.05 {res['pyro']['tpr_at_fpr_0.05']:.2f})")
        ax.axvline(0.05, color="k", lw=0.8, alpha=0.5)
        ax.plot([0, 1], [0, 1], color="0.7", lw=0.6)
        ax.set_xlim(0, lim)
        ax.set_ylim(0, 1.0)
        ax.set_xlabel("false positive rate (reports of non-complying flights)")
        ax.set_ylabel("true positive rate (reports of complying flights)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    axes[1].set_title("zoom: FPR ≤ 0.2", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
