"""Pyro-fitted behavior classifier (issue 9, item 4): a scikit-learn estimator and its Pyro model.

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

The ROC comparison with the thesis's threshold classifier (algs. 3–4), on simulated and TrajAir
data, is an experiment: :mod:`hier_intent.learning.experiments.behavior_comparison`.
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

from hier_intent.inference.behavior_hmm import (FEATURES, MODEL_FEATURES, EmissionParams, FeatureMatrix, behavior_filter,
                                                emission_log_likelihood, feature_matrix)
from hier_intent.inference.classifier import ClassifierParams
from hier_intent.jsonio import write_json
from hier_intent.learning.pyro_hmm import lbfgs_map, torch_threads

__all__ = ["PyroBehaviorClassifier", "BEHAVIOR_CLASSIFIER_FORMAT", "BEHAVIOR_CLASSIFIER_VERSION",
           "FEATURES", "MODEL_FEATURES"]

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
        Default :class:`hier_intent.inference.classifier.ClassifierParams`'s p_cl_min (1e-4).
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
                 init: str = "threshold", init_p_cl_min: float = ClassifierParams().p_cl_min, dtype: str = "float64",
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
        losses, est = self._map_estimate(model, init)
        em, start, P = self._fitted_params(est)
        self.swapped_ = False
        if not (lab >= 0).any() and self._classes_swapped(em, init["classes"], zs, a, fm):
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

    def _map_estimate(self, model, init: dict):
        """The MAP fit (``AutoDelta`` + L-BFGS or Adam) from ``init``: (losses, {site: estimate});
        ValueError when the loss ends non-finite."""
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
        return losses, est

    def _fitted_params(self, est: dict):
        """MAP site values → (EmissionParams, π0 (2,), P (2, 2)), normalised, in the fit's class order."""
        K = int(self.n_components)
        logw = np.log(est["weights"]) if K > 1 else np.zeros((2, 1))
        logw = logw - np.logaddexp.reduce(logw, axis=1, keepdims=True)
        em = EmissionParams(logw, est["mean"], self.sd_floor + est["sd"],
                            np.clip(est["p_bound"], np.nextafter(0, 1), np.nextafter(1, 0)))
        start = est["start"] / est["start"].sum()
        s = est["stay"] if self.switch_prob is None else np.full(2, 1.0 - float(self.switch_prob))
        return em, start, np.array([[s[0], 1 - s[0]], [1 - s[1], s[1]]])

    def _classes_swapped(self, em: EmissionParams, r0: np.ndarray, zs, a, fm: FeatureMatrix) -> bool:
        """Label switching of an unlabelled fit (module docstring): True when class 0 is "complying".

        ``init="threshold"``: complying = the class whose emissions agree with alg. 3's initial split
        ``r0`` (mean log-likelihood ratio higher on the reports alg. 3 called complying);
        ``init="median"``: the class with the higher expected standardised Q1 feature."""
        if self.init == "threshold":
            llr = np.diff(emission_log_likelihood(em, zs, a, fm.continuous), axis=1)[:, 0]
            return bool(0 < r0.sum() < r0.size and llr[r0 == 1].mean() < llr[r0 == 0].mean())
        q = next(n for n in ("log_q1_best", "log_q1_all") if n in fm.names)
        d = fm.names.index(q)
        zmin = float(zs[~a[:, d], d].min()) if (~a[:, d]).any() else 0.0
        w = np.exp(em.log_weights)
        score = (w * ((1 - em.p_bound[..., d]) * em.mean[..., d] + em.p_bound[..., d] * zmin)).sum(axis=1)
        return bool(score[1] < score[0])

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
        """Write the versioned JSON file (format ``hier-intent-behavior-classifier``, version 1).

        Strict JSON (:func:`hier_intent.jsonio.write_json`): a non-finite number (e.g. a diverged
        loss in ``loss_history``) is written as ``null`` and read back as NaN by :meth:`load`.
        """
        return write_json(path, self.to_dict(), indent=None)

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
            obj.log_likelihood_ = _float_or_nan(f["log_likelihood"])
            obj.n_reports_ = int(f["n_reports"])
            obj.n_sequences_ = int(f["n_sequences"])
            obj.loss_history_ = np.array([_float_or_nan(v) for v in f["loss_history"]], float)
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


def _float_or_nan(v) -> float:
    """A number of a strict-JSON file: ``null`` (a non-finite value written by :meth:`PyroBehaviorClassifier.save`) → NaN."""
    return float("nan") if v is None else float(v)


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
