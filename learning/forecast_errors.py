"""Learning how the position error of predicted paths grows with look-ahead (issue 19, ``docs/forecast.md``).

:class:`ForecastErrorLearner` (scikit-learn estimator contract) learns, for each path kind k
(e.g. the tracker's ``intent`` and ``mode_only`` paths, or a baseline's single path), the
along-track, cross-track and vertical s.d. σ_k(t_q) of the Gaussian every path of that kind
carries in :class:`hier_intent.inference.forecast.ForecastMixture`:

1. **EM on training residuals, one mixture per look-ahead.** The path probabilities w_c are
   fixed (they are the path model's); E step: responsibility r_cq ∝ w_cq N(y_q; μ_cq, Σ_cq) of
   each path for what the aircraft flew at t_q (log space); M step: σ²_{k,q,a} = Σ r_cq ρ²_{cqa}
   / Σ r_cq over the paths of kind k, ρ the residual in the path's (along, cross, vertical)
   axes. Then σ is made non-decreasing in look-ahead (running maximum) and floored at
   ``min_sigma_m``.
   With ``blend_kind`` (a dead-reckoning path appended to every window) the mixture also gives
   that kind a share λ_q per look-ahead, the path probabilities sharing 1 − λ_q. λ_q is chosen
   by 2-fold cross-fitting over flights (default): for each value of :data:`BLEND_GRID`, σ is
   fitted with λ held there on one fold's flights and the other fold's log-likelihood summed,
   both ways; the λ of the largest held-out likelihood is kept (``blend_fit="em"``: λ_q is the
   mean responsibility of that kind, in-sample). λ = 1 is the dead-reckoning Gaussian alone, so
   the paths get weight only where they raise the held-out likelihood.
2. **Calibration scale**, a choice made on training data only: one factor s_q per look-ahead,
   found by 2-fold cross-fitting over flights (σ fitted on one fold's flights, the held-out
   fold's coverage of the ``calibrate`` region measured, both ways pooled) and bisection so that
   the held-out coverage equals ``calibrate`` (default 0.9). The Gaussian is a model of heavier
   tailed errors; the scale trades a little likelihood for regions that hold what they claim.

Look-ahead times between the learned ones are interpolated linearly in σ (from ``min_sigma_m``
at 0 s); beyond the last, σ continues along the last segment's slope. The fit saves to a
versioned JSON file (:meth:`ForecastErrorLearner.save`, :func:`load_forecast_errors`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.special import logsumexp
from sklearn.base import BaseEstimator

from hier_intent.inference.forecast import ForecastInputs, ForecastMixture, gaussian_log_density, local_axes_residuals, \
    track_directions

__all__ = ["BLEND_GRID", "ForecastInputs", "inputs_from_predictions", "sigma_columns", "ForecastErrorLearner", "load_forecast_errors", "FILE_FORMAT", "FILE_VERSION"]

#: Values of the dead-reckoning share λ tried by the cross-fitting (``blend_fit="crossfit"``).
BLEND_GRID = np.array([0.001, 0.01, 0.03, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99, 0.999])
#: Name and version written into every saved fit.
FILE_FORMAT, FILE_VERSION = "hier-intent forecast errors", 1


def inputs_from_predictions(rows, n_windows: int, kinds=("intent", "mode_only"), kind_column: str = "source",
                            max_paths: int | None = None) -> ForecastInputs:
    """:class:`ForecastInputs` from path-prediction rows (the tracker's
    :func:`hier_intent.inference.tracker.predict_reports` table with an int ``window`` column in
    [0, ``n_windows``)).

    Each window's paths (``path``, one row per look-ahead, the same look-ahead times for every
    path) become its components, most probable first (``max_paths`` kept at most); the weights
    are the ``path_probability`` values renormalised over the paths kept; ``kind_column`` names
    the path kind (a value not in ``kinds``: ValueError). Every window must have a path.
    """
    import pandas as pd

    g = rows.sort_values(["window", "path_probability", "path", "lookahead_s"],
                         ascending=[True, False, True, True], kind="stable")
    la = np.sort(g["lookahead_s"].unique().astype(float))
    Q = la.size
    if len(g) % Q:
        raise ValueError("every path must have a row at every look-ahead time")
    pos = g[["east_m", "north_m", "alt_m"]].to_numpy(float).reshape(-1, Q, 3)
    win = g["window"].to_numpy(np.int64)[::Q]
    prob = g["path_probability"].to_numpy(float)[::Q]
    names = {k: i for i, k in enumerate(kinds)}
    kv = g[kind_column].to_numpy()[::Q]
    bad = sorted({str(v) for v in kv if v not in names})
    if bad:
        raise ValueError(f"path kinds {bad} not in {tuple(kinds)}")
    kind = np.array([names[v] for v in kv], np.int64)
    rank = pd.Series(win).groupby(win).cumcount().to_numpy()
    keep = (rank < max_paths) if max_paths else np.ones(win.size, bool)
    if np.any((win < 0) | (win >= n_windows)):
        raise ValueError("window index out of range in the path predictions")
    C = int(rank[keep].max()) + 1 if keep.any() else 1
    M = np.zeros((n_windows, C, Q, 3))
    W = np.zeros((n_windows, C))
    K = np.full((n_windows, C), -1, np.int64)
    w_, r_ = win[keep], rank[keep]
    M[w_, r_], W[w_, r_], K[w_, r_] = pos[keep], prob[keep], kind[keep]
    tot = W.sum(1, keepdims=True)
    if np.any(tot <= 0):
        raise ValueError(f"{int((tot <= 0).sum())} windows have no path with positive probability")
    return ForecastInputs(la, M, W / tot, K)


class ForecastErrorLearner(BaseEstimator):
    """Covariance growth per path kind, learned from training residuals (module docstring).

    Parameters
    ----------
    kinds : tuple of str
        Names of the path kinds (``ForecastInputs.kind`` indexes them).
    blend_kind : str or None
        A kind (e.g. ``"cv"``, a dead-reckoning path appended to every window) whose share λ_q of
        the mixture at each look-ahead is learned by the same EM instead of coming from the path
        probabilities: w_cq = (1 − λ_q) w_c for the other paths (renormalised), λ_q for it.
    blend_fit : {"crossfit", "em"}
        How λ_q is learned: ``"crossfit"`` (default) — on :data:`BLEND_GRID` by the held-out
        log-likelihood of 2-fold cross-fitting over flights (σ refitted per fold); ``"em"`` — by
        the EM with σ, in-sample.
    n_iter : int
        EM iterations at most.
    min_sigma_m : float, m
        Floor of every s.d. (also σ at 0 s for interpolation).
    calibrate : float or None
        Region probability the cross-fitted scale makes hold (None: no scale, s_q = 1).
    n_samples : int
        Monte Carlo draws per window for the region masses of the calibration.
    max_calibration_windows : int
        Held-out windows used per fold for the calibration (a random subset beyond that).
    random_state : int
        Seed of the calibration's ``numpy.random.Generator`` (fold subsets, draws).

    Attributes
    ----------
    lookahead_s_ : (Q,) s
    sigma_raw_ : (K, Q, 3) m, the EM fit on every training window
    blend_share_ : (Q,) λ_q of ``blend_kind`` (0 without one)
    share_crossfit_ : dict, the grid and held-out log-likelihoods behind a cross-fitted λ ({} otherwise)
    scale_ : (Q,) calibration factors
    sigma_ : (K, Q, 3) m, ``sigma_raw_ × scale_`` made non-decreasing in look-ahead
    coverage_crossfit_ : dict, the held-out coverage of the ``calibrate`` region before / after the scale
    n_windows_ : int
    """

    def __init__(self, kinds=("intent", "mode_only"), blend_kind: str | None = None, blend_fit: str = "crossfit",
                 n_iter: int = 50, min_sigma_m: float = 5.0,
                 calibrate: float | None = 0.9, n_samples: int = 200, max_calibration_windows: int = 4000,
                 random_state: int = 0):
        self.kinds = kinds
        self.blend_kind = blend_kind
        self.blend_fit = blend_fit
        self.n_iter = n_iter
        self.min_sigma_m = min_sigma_m
        self.calibrate = calibrate
        self.n_samples = n_samples
        self.max_calibration_windows = max_calibration_windows
        self.random_state = random_state

    # --- fitting -------------------------------------------------------------------------
    def _share_fixed(self) -> np.ndarray | None:
        """λ held fixed in the calibration's refits: the cross-fitted share (None: EM learns it)."""
        return self.blend_share_ if self.blend_fit == "crossfit" and self.share_crossfit_ else None

    def _blend_mask(self, X: ForecastInputs) -> np.ndarray:
        """(N, C) components of the blended kind (all False without ``blend_kind``)."""
        if self.blend_kind is None:
            return np.zeros(X.kind.shape, bool)
        return (X.kind == list(self.kinds).index(self.blend_kind)) & (X.weights > 0)

    def _em(self, X: ForecastInputs, y: np.ndarray, lam_fixed: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
        """EM per look-ahead for σ (K, Q, 3) and the blended kind's share λ (Q,) (module docstring, item 1);
        with ``lam_fixed`` (Q,) the share is held at it and only σ is fitted."""
        K, Q = len(self.kinds), X.means.shape[2]
        d = track_directions(X.means)
        rho2 = local_axes_residuals(y[:, None], X.means, d) ** 2  # (N, C, Q, 3)
        onehot = np.stack([X.kind == k for k in range(K)], -1) & (X.weights > 0)[..., None]  # (N, C, K)
        b = self._blend_mask(X)
        has_b = b.any(1)
        lam = np.where(np.full(Q, has_b.any()), 0.5, 0.0) if lam_fixed is None else np.asarray(lam_fixed, float)
        w0 = _path_weights(X.weights, b, np.zeros(Q))
        pooled = np.sqrt(np.maximum(np.einsum("ncq,ncqa->qa", w0, rho2) / len(X), self.min_sigma_m ** 2))
        sig = np.broadcast_to(pooled, (K, Q, 3)).copy()
        prev = -np.inf
        for _ in range(int(self.n_iter)):
            w = _path_weights(X.weights, b, lam)
            with np.errstate(divide="ignore"):
                lc = np.log(w) + gaussian_log_density(np.sqrt(rho2), sig[np.maximum(X.kind, 0)])  # (N, C, Q)
            ll = logsumexp(lc, axis=1)  # (N, Q)
            r = np.exp(lc - ll[:, None])
            num = np.einsum("ncq,nck,ncqa->kqa", r, onehot, rho2)
            den = np.einsum("ncq,nck->kq", r, onehot)
            fit = np.sqrt(np.maximum(num / np.maximum(den, 1e-12)[..., None], self.min_sigma_m ** 2))
            sig = np.where((den > 1e-9)[..., None], fit, pooled)
            if has_b.any() and lam_fixed is None:
                lam = np.clip((r * b[:, :, None]).sum(1)[has_b].mean(0), 1e-6, 1 - 1e-6)
            tot = float(ll.sum())
            if abs(tot - prev) <= 1e-7 * abs(tot):
                break
            prev = tot
        return np.maximum.accumulate(sig, axis=1), lam

    def _folds(self, groups, rng) -> np.ndarray:
        """Fold (0 / 1) of every window: whole flights (``groups``) drawn into two folds."""
        u, inv = np.unique(np.asarray(groups), return_inverse=True)
        return rng.permutation(u.size)[inv] % 2

    def _crossfit_share(self, X, y, groups, rng) -> tuple[np.ndarray, dict]:
        """The blended kind's share λ_q chosen on :data:`BLEND_GRID` by cross-fitting over flights:
        σ fitted by EM with λ held at each grid value on one fold, the held-out log-likelihood of
        the other fold summed both ways; per look-ahead the λ of the largest (module docstring, item 1)."""
        Q = X.means.shape[2]
        fold = self._folds(groups, rng)
        if fold.min() == fold.max():  # one flight only: in-sample
            fold = np.arange(len(X)) % 2
        ll = np.zeros((BLEND_GRID.size, Q))
        for f in (0, 1):
            fit, out = fold != f, fold == f
            Xf, Xo = X.subset(fit), X.subset(out)
            for g, lam in enumerate(BLEND_GRID):
                sig, _ = self._em(Xf, y[fit], np.full(Q, lam))
                mix = _mixture(Xo, sig, _path_weights(Xo.weights, self._blend_mask(Xo), np.full(Q, lam)))
                ll[g] += mix.log_density(y[out]).sum(0)
        best = BLEND_GRID[np.argmax(ll, 0)]
        return best, {"grid": BLEND_GRID.tolist(), "held_out_log_likelihood": ll.tolist(), "n_windows": int(len(X))}

    def _held_out_masses(self, X, y, groups, rng):
        """Per fold (σ fitted on the other fold): the held-out inputs, truth and σ — a list."""
        fold = self._folds(groups, rng)
        parts = []
        for f in (0, 1):
            fit, out = fold != f, fold == f
            if not fit.any() or not out.any():
                fit = out = np.ones(len(X), bool)  # one flight only: in-sample
            sig, lam = self._em(X.subset(fit), y[fit], self._share_fixed())
            idx = np.flatnonzero(out)
            if idx.size > self.max_calibration_windows:
                idx = np.sort(rng.choice(idx, self.max_calibration_windows, replace=False))
            parts.append((X.subset(idx), y[idx], sig, lam))
        return parts

    def _coverage(self, parts, scale, seed) -> np.ndarray:
        """Held-out coverage (Q,) of the ``calibrate`` region at per-look-ahead ``scale`` (Q,)."""
        hits = n = 0
        for Xh, yh, sig, lam in parts:
            mix = _mixture(Xh, sig * scale[None, :, None], _path_weights(Xh.weights, self._blend_mask(Xh), lam))
            m = mix.hpd_mass(yh, np.random.default_rng(seed), self.n_samples)
            hits = hits + (m <= self.calibrate).sum(0)
            n += m.shape[0]
        return hits / max(n, 1)

    def _calibration_scale(self, X, y, groups, rng) -> tuple[np.ndarray, dict]:
        """Bisection in log s_q so that the cross-fitted coverage equals ``calibrate`` (item 2)."""
        Q = X.means.shape[2]
        parts = self._held_out_masses(X, y, groups, rng)
        seed = int(rng.integers(2 ** 31))
        before = self._coverage(parts, np.ones(Q), seed)
        lo, hi = np.full(Q, np.log(0.2)), np.full(Q, np.log(8.0))
        for _ in range(12):
            mid = 0.5 * (lo + hi)
            cov = self._coverage(parts, np.exp(mid), seed)
            lo, hi = np.where(cov < self.calibrate, mid, lo), np.where(cov < self.calibrate, hi, mid)
        scale = np.exp(0.5 * (lo + hi))
        after = self._coverage(parts, scale, seed)
        return scale, {"level": float(self.calibrate), "before": before.tolist(), "after": after.tolist(),
                       "n_windows": int(sum(len(p[0]) for p in parts))}

    def fit(self, X: ForecastInputs, y, groups=None) -> "ForecastErrorLearner":
        """Learn σ_k(t_q) from ``X`` (training windows) and what was flown ``y`` (N, Q, 3) m.

        ``groups`` (N,): the flight of each window (cross-fitting keeps a flight in one fold);
        default one group per window.
        """
        y = np.asarray(y, float)
        if y.shape != (len(X), X.means.shape[2], 3):
            raise ValueError(f"y must be ({len(X)}, {X.means.shape[2]}, 3), got {y.shape}")
        if len(X) == 0:
            raise ValueError("no training window to learn the forecast errors from")
        if np.any(X.kind[X.weights > 0] >= len(self.kinds)) or np.any(X.kind[X.weights > 0] < 0):
            raise ValueError(f"kind must index kinds {tuple(self.kinds)} for every path with positive weight")
        rng = np.random.default_rng(self.random_state)
        self.lookahead_s_ = np.asarray(X.lookahead_s, float)
        g = np.arange(len(X)) if groups is None else np.asarray(groups)
        self.share_crossfit_ = {}
        if self.blend_kind is not None and self.blend_fit == "crossfit" and self._blend_mask(X).any() and len(X) > 1:
            self.blend_share_, self.share_crossfit_ = self._crossfit_share(X, y, g, rng)
        else:
            self.blend_share_ = None
        self.sigma_raw_, self.blend_share_ = self._em(X, y, self.blend_share_)
        Q = self.lookahead_s_.size
        if self.calibrate is None:
            self.scale_, self.coverage_crossfit_ = np.ones(Q), {}
        else:
            self.scale_, self.coverage_crossfit_ = self._calibration_scale(X, y, g, rng)
        self.sigma_ = np.maximum.accumulate(self.sigma_raw_ * self.scale_[None, :, None], axis=1)
        self.n_windows_ = len(X)
        return self

    # --- use -----------------------------------------------------------------------------
    def sigma_at(self, lookahead_s) -> np.ndarray:
        """σ (K, Q', 3) m at look-ahead times ``lookahead_s`` (Q',) s (module docstring: interpolation)."""
        t = np.asarray(lookahead_s, float)
        T = np.r_[0.0, self.lookahead_s_]
        out = np.empty((len(self.kinds), t.size, 3))
        for k in range(len(self.kinds)):
            for a in range(3):
                S = np.r_[self.min_sigma_m, self.sigma_[k, :, a]]
                v = np.interp(t, T, S)
                slope = (S[-1] - S[-2]) / (T[-1] - T[-2])
                out[k, :, a] = np.where(t > T[-1], S[-1] + slope * (t - T[-1]), v)
        return np.maximum(out, self.min_sigma_m)

    def mixture(self, X: ForecastInputs) -> ForecastMixture:
        """The predictive mixture of ``X`` with the learned σ of each path's kind."""
        lam = np.array([np.interp(t, self.lookahead_s_, self.blend_share_) for t in np.asarray(X.lookahead_s, float)])
        return _mixture(X, self.sigma_at(X.lookahead_s), _path_weights(X.weights, self._blend_mask(X), lam))

    def to_record(self) -> dict:
        """JSON-ready record of the fit (format name, version, kinds, σ per kind, scale)."""
        return {"format": FILE_FORMAT, "version": FILE_VERSION, "kinds": list(self.kinds),
                "min_sigma_m": float(self.min_sigma_m), "calibrate": self.calibrate,
                "lookahead_s": self.lookahead_s_.tolist(), "scale": self.scale_.tolist(),
                "sigma_m": {k: {a: self.sigma_[i, :, j].tolist() for j, a in enumerate(("along", "cross", "vertical"))}
                            for i, k in enumerate(self.kinds)},
                "sigma_raw_m": self.sigma_raw_.tolist(),
                "blend_kind": self.blend_kind, "blend_fit": self.blend_fit, "blend_share": self.blend_share_.tolist(), "n_windows": int(self.n_windows_),
                "coverage_crossfit": self.coverage_crossfit_}

    def save(self, path) -> Path:
        """Write :meth:`to_record` to ``path`` (strict JSON, atomic)."""
        from hier_intent.jsonio import write_json

        return write_json(path, self.to_record())


def _path_weights(weights: np.ndarray, blend: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Per-look-ahead weights (N, C, Q): (1 − λ_q) × the other paths' weights renormalised, and
    λ_q shared equally by the ``blend`` components (N, C); a window without one keeps its paths'."""
    lam = np.asarray(lam, float)
    wp = np.where(blend, 0.0, weights)
    wp = wp / np.where(wp.sum(1, keepdims=True) > 0, wp.sum(1, keepdims=True), 1.0)
    nb = blend.sum(1, keepdims=True)
    wb = blend / np.maximum(nb, 1)
    has = (nb > 0)[:, :, None]
    only_b = (wp.sum(1, keepdims=True) == 0)[:, :, None]  # a window of blend components only
    lq = np.where(only_b, 1.0, np.where(has, lam[None, None, :], 0.0))
    return (1.0 - lq) * wp[:, :, None] + lq * wb[:, :, None]


def _mixture(X: ForecastInputs, sigma_kq: np.ndarray, weights: np.ndarray) -> ForecastMixture:
    """ForecastMixture of ``X`` with σ (K, Q, 3) by kind (padding gets kind 0's) and weights (N, C, Q)."""
    return ForecastMixture(X.lookahead_s, X.means, weights, sigma_kq[np.maximum(X.kind, 0)], X.kind)


def load_forecast_errors(path) -> ForecastErrorLearner:
    """A fitted :class:`ForecastErrorLearner` from a file written by :meth:`ForecastErrorLearner.save`
    (ValueError naming the file when it is not one, or of another version)."""
    import json

    rec = json.loads(Path(path).read_text())
    if not isinstance(rec, dict) or rec.get("format") != FILE_FORMAT:
        raise ValueError(f"{path}: not a forecast-errors file")
    if rec.get("version") != FILE_VERSION:
        raise ValueError(f"{path}: forecast-errors file version {rec.get('version')}, expected {FILE_VERSION}")
    lr = ForecastErrorLearner(kinds=tuple(rec["kinds"]), blend_kind=rec["blend_kind"], min_sigma_m=rec["min_sigma_m"],
                              calibrate=rec["calibrate"], blend_fit=rec.get("blend_fit", "em"))
    lr.blend_share_ = np.asarray(rec["blend_share"], float)
    lr.lookahead_s_ = np.asarray(rec["lookahead_s"], float)
    lr.scale_ = np.asarray(rec["scale"], float)
    lr.sigma_raw_ = np.asarray(rec["sigma_raw_m"], float)
    lr.sigma_ = np.stack([np.stack([rec["sigma_m"][k][a] for a in ("along", "cross", "vertical")], -1)
                          for k in lr.kinds]).astype(float)
    lr.n_windows_ = int(rec["n_windows"])
    lr.coverage_crossfit_ = rec.get("coverage_crossfit", {})
    return lr


def sigma_columns(rows, errors: ForecastErrorLearner, kind_column: str = "source"):
    """``rows`` (path predictions, e.g. :func:`hier_intent.inference.tracker.predict_reports`) with the
    s.d. of each path point added: ``sigma_along_m``, ``sigma_cross_m``, ``sigma_vertical_m``
    (σ of the row's path kind at its ``lookahead_s``, :meth:`ForecastErrorLearner.sigma_at`).

    The columns describe each path's Gaussian; the mixture weights are the rows' path
    probabilities renormalised per report (without the dead-reckoning share, which belongs to a
    window's extra straight-line path). ValueError when a row's kind is not one of the learner's.
    """
    kinds = {k: i for i, k in enumerate(errors.kinds)}
    kv = rows[kind_column].to_numpy()
    bad = sorted({str(v) for v in set(kv) if v not in kinds})
    if bad:
        raise ValueError(f"path kinds {bad} not in the forecast errors' kinds {tuple(errors.kinds)}")
    la = np.unique(rows["lookahead_s"].to_numpy(float))
    sig = errors.sigma_at(la)  # (K, Q, 3)
    k = np.array([kinds[v] for v in kv], np.int64)
    q = np.searchsorted(la, rows["lookahead_s"].to_numpy(float))
    out = rows.copy()
    for j, a in enumerate(("along", "cross", "vertical")):
        out[f"sigma_{a}_m"] = sig[k, q, j]
    return out
