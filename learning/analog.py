"""Analog (nearest-neighbour) forecasts of the true track: how predictable the test traffic is.

A diagnostic, not part of the thesis's inference chain: it measures how well *any* predictor that
sees the aircraft's true current state and its recent track could do on a given traffic mix, so
that a miss of an absolute bound (thesis §6.1.3: RMS < 1 NM at 200 s) can be read against the
traffic's own randomness (which behavior comes next, how far the downwind is extended, speeds).

:class:`AnalogForecaster` (scikit-learn contract) is a k-nearest-neighbour regressor
(:class:`sklearn.neighbors.NearestNeighbors`) of the displacement
x(t + τ) − x(t) on the features

    φ(t) = [x(t), T_v · v(t), w_h · x(t − h) for h in ``history_s``]   (m; ENU, 3-D)

built from truth tables (``east_m``, ``north_m``, ``alt_m``, ``v_east_mps``, ``v_north_mps``,
``v_up_mps``) of whole flights. The mean of the neighbours' displacements is the conditional-mean
(minimum-MSE) estimate as the number of training flights grows, so its RMS error approaches the
error floor of predictors that use only φ. :func:`predictability_bound` scores it against the
straight-line propagation of the same true state on every ``stride``-th report of the test
flights.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from sklearn.base import BaseEstimator
from sklearn.neighbors import NearestNeighbors

__all__ = ["AnalogForecaster", "analog_features", "predictability_bound"]

_POS = ("east_m", "north_m", "alt_m")
_VEL = ("v_east_mps", "v_north_mps", "v_up_mps")


def _flights(truth: pd.DataFrame):
    """Truth sorted by (flight, t) and the start/stop rows of each flight."""
    missing = [c for c in ("flight_id", "t") + _POS + _VEL if c not in truth.columns]
    if missing:
        raise ValueError(f"truth table lacks the columns {missing}")
    tr = truth.sort_values(["flight_id", "t"], kind="stable")
    x = tr[list(_POS + _VEL)].to_numpy(float)
    t = tr["t"].to_numpy(float)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(t))):
        raise ValueError("truth table has NaN positions, velocities or times")
    fid = tr["flight_id"].astype(str).to_numpy()
    cut = np.flatnonzero(fid[1:] != fid[:-1]) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [len(tr)]])
    within = np.ones(max(len(t) - 1, 0), bool)
    within[cut - 1] = False  # steps between two flights
    if np.any(np.diff(t)[within] <= 0):
        raise ValueError("truth times must increase strictly within each flight")
    return t, x, starts, stops


def _at_time(t, starts, stops, rows, times):
    """Row of each query's flight at or just before ``times`` (B, H) (clipped to the flight's rows)
    and whether that row lies within 0.5 s of the time."""
    flight = np.repeat(np.arange(len(starts)), stops - starts)  # flight index of every row
    t0 = float(t.min()) if len(t) else 0.0
    span = float(t.max() - t0) + 1.0e4 if len(t) else 1.0
    keys = flight * span + (t - t0)  # increasing: rows are sorted by (flight, t)
    f = flight[rows][:, None]
    q = f * span + (times - t0)
    j = np.clip(np.searchsorted(keys, q + 0.5, side="right") - 1, starts[f], stops[f] - 1)
    return j, np.abs(keys[j] - q) <= 0.5


def analog_features(truth: pd.DataFrame, stride: int, history_s=(30.0, 60.0, 120.0), velocity_time_s: float = 30.0,
                    history_weight: float = 0.5, lookahead_s=()):
    """Features φ (module docstring) and future displacements at every ``stride``-th report.

    Parameters
    ----------
    truth : DataFrame
        Truth rows of whole flights (SI, ENU).
    stride : int
        Every ``stride``-th report of each flight.
    history_s : tuple of float, s
        Past times h of the track features (before the flight's start: its first position).
    velocity_time_s : float, s
        T_v, the velocity's scale into metres.
    history_weight : float
        w_h of the past positions.
    lookahead_s : tuple of float, s
        Look-aheads τ of the targets.

    Returns
    -------
    phi : (B, 6 + 3 H) m
    x_now : (B, 3) m
        The current true position.
    v_now : (B, 3) m/s
    disp : (B, Q, 3) m
        x(t + τ) − x(t), NaN where the flight has ended.
    """
    if int(stride) < 1:
        raise ValueError(f"stride must be ≥ 1, got {stride}")
    t, x, starts, stops = _flights(truth)
    rows = np.concatenate([np.arange(a, b, int(stride)) for a, b in zip(starts, stops)]) if len(starts) else \
        np.zeros(0, np.int64)
    P, V = x[:, :3], x[:, 3:]
    feats = [P[rows], velocity_time_s * V[rows]]
    if history_s:
        j, _ = _at_time(t, starts, stops, rows, t[rows][:, None] - np.asarray(history_s, float)[None, :])
        feats += [history_weight * P[j[:, k]] for k in range(j.shape[1])]
    la = np.asarray(lookahead_s, float)
    disp = np.full((len(rows), len(la), 3), np.nan)
    if len(la):
        j, ok = _at_time(t, starts, stops, rows, t[rows][:, None] + la[None, :])
        disp = np.where(ok[..., None], P[j] - P[rows][:, None, :], np.nan)
    return np.column_stack(feats), P[rows], V[rows], disp


class AnalogForecaster(BaseEstimator):
    """k-NN forecast of future displacement on the state and track (module docstring).

    One neighbour index over the training reports' features; the forecast at look-ahead τ is the
    mean displacement of the k neighbours whose flight lasts to t + τ.

    Parameters
    ----------
    lookahead_s : tuple of float, s
        Look-aheads τ.
    n_neighbors : int
        k.
    history_s, velocity_time_s, history_weight
        See :func:`analog_features`.
    stride : int
        Training reports: every ``stride``-th of each flight.

    Attributes
    ----------
    index_ : sklearn.neighbors.NearestNeighbors
    targets_ : (n_train, Q, 3) float32, m
        The training reports' displacements (NaN where the flight has ended).
    n_train_ : int
        Training reports.
    """

    def __init__(self, lookahead_s=(100.0, 200.0, 300.0), n_neighbors: int = 20, history_s=(30.0, 60.0, 120.0),
                 velocity_time_s: float = 30.0, history_weight: float = 0.5, stride: int = 5):
        self.lookahead_s = lookahead_s
        self.n_neighbors = n_neighbors
        self.history_s = history_s
        self.velocity_time_s = velocity_time_s
        self.history_weight = history_weight
        self.stride = stride

    def _phi(self, truth, stride):
        return analog_features(truth, stride, self.history_s, self.velocity_time_s, self.history_weight,
                               self.lookahead_s)

    def features(self, position, velocity, history=()) -> np.ndarray:
        """φ (module docstring) of current estimates: ``position`` (B, 3) m, ``velocity`` (B, 3) m/s and
        one (B, 3) past position per ``history_s`` entry."""
        if len(history) != len(self.history_s):
            raise ValueError(f"need {len(self.history_s)} past positions, got {len(history)}")
        return np.column_stack([np.asarray(position, float), self.velocity_time_s * np.asarray(velocity, float)]
                               + [self.history_weight * np.asarray(h, float) for h in history])

    def fit(self, truth: pd.DataFrame) -> "AnalogForecaster":
        """Fit on the truth of training flights; returns self."""
        phi, _, _, disp = self._phi(truth, self.stride)
        if len(phi) == 0:
            raise ValueError("no training reports")
        self.index_ = NearestNeighbors(n_neighbors=min(int(self.n_neighbors), len(phi))).fit(phi)
        self.targets_ = disp.astype(np.float32)
        self.n_train_ = len(phi)
        return self

    def predict_features(self, phi: np.ndarray) -> np.ndarray:
        """Predicted displacements (B, Q, 3) m for features ``phi`` (B, F); NaN at a τ where no
        neighbour's flight lasts."""
        phi = np.asarray(phi, float)
        Q = self.targets_.shape[1]
        if len(phi) == 0:
            return np.zeros((0, Q, 3))
        idx = self.index_.kneighbors(phi, return_distance=False)  # (B, k)
        T = self.targets_[idx].astype(float)  # (B, k, Q, 3)
        ok = np.isfinite(T[..., 0])
        n = ok.sum(axis=1)  # (B, Q)
        tot = np.where(ok[..., None], T, 0.0).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where((n > 0)[..., None], tot / np.maximum(n, 1)[..., None], np.nan)


def predictability_bound(train_truth: pd.DataFrame, test_truth: pd.DataFrame, *, lookahead_s=(100.0, 200.0, 300.0),
                         stride: int = 10, train_stride: int = 5, n_neighbors: int = 20) -> dict:
    """RMS error of the analog forecast vs straight-line propagation of the same true state.

    Parameters
    ----------
    train_truth, test_truth : DataFrame
        Truth of the training and the test flights (the caller chooses which, e.g. the complying ones).
    lookahead_s : tuple of float, s
    stride, train_stride : int
        Test / training reports used: every n-th of each flight.
    n_neighbors : int

    Returns
    -------
    dict
        ``lookahead_s``; ``rms_analog_m`` and ``rms_state_only_true_m`` (lists per τ);
        ``n_reports`` per τ; ``n_train_reports``; ``n_train_flights``, ``n_test_flights``; settings.
    """
    f = AnalogForecaster(lookahead_s=tuple(lookahead_s), n_neighbors=n_neighbors, stride=train_stride).fit(train_truth)
    phi, _, v, disp = f._phi(test_truth, stride)
    pred = f.predict_features(phi)
    la = np.asarray(lookahead_s, float)
    ok = np.isfinite(disp[..., 0]) & np.isfinite(pred[..., 0])
    e_an = np.sum((pred - disp) ** 2, axis=-1)
    e_so = np.sum((v[:, None, :] * la[None, :, None] - disp) ** 2, axis=-1)  # x(t) + v τ

    def rms(e):
        return [float(np.sqrt(e[ok[:, q], q].mean())) if ok[:, q].any() else None for q in range(len(la))]

    return {"lookahead_s": [float(v) for v in la], "rms_analog_m": rms(e_an), "rms_state_only_true_m": rms(e_so),
            "n_reports": [int(v) for v in ok.sum(axis=0)], "n_train_reports": int(f.n_train_),
            "n_train_flights": int(train_truth["flight_id"].nunique()),
            "n_test_flights": int(test_truth["flight_id"].nunique()),
            "n_neighbors": int(n_neighbors), "history_s": list(f.history_s), "stride": int(stride)}
