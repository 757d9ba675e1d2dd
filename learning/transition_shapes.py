"""Transition shapes learned from tracks: how aircraft fly between navigation states (issue 22).

The thesis's chapter-7 extension (docs/thesis.md §7): navigation states carry speed and heading
distributions, and each transition i → j of the chain carries how real aircraft fly it — speed,
turn-rate and climb-rate profiles with their spread, and the total heading change. Learned from
any :class:`~hier_intent.navigation.NavigationModel` and the tracks it was learned on
(canonical reports: ``flight_id``, ``t``, ``east_m``, ``north_m``, ``alt_m``); nothing here is
specific to one airport or data set.

Association. A report is *at* state s when s is its nearest state in the normalised distance
d² = |x_h − μ_h(s)|² / σ_h²(s) + (z − μ_z(s))² / σ_z²(s) and d ≤ ``gate_sigma``. A flight's
visits are the runs of reports at one state; two consecutive visits of different states a, b
(no data gap over ``max_gap_s`` between them, at most ``max_transit_s`` apart) are one flown
transition a → b, from the last report at a to the first at b.

Shapes per transition (``transitions_``), from 1-s differences of the reports in between:
duration, speed V = |Δx_h|/Δt, turn rate ψ̇ = wrap(Δψ)/Δt, climb rate ż = Δz/Δt — mean and
standard deviation over the flown transitions at ``n_profile`` equal fractions of the
transition's duration — and the total heading change Σ wrap(Δψ) (signed, ° right positive) and
its largest absolute value (``max_abs_turn_deg``). Per state (``states_``): ground speed mean /
s.d. and the circular mean / s.d. of the heading of the reports at it.

:meth:`TransitionShapes.to_record` is the plain-JSON record kept in the model file
(:func:`attach_shapes`: ``model.learner["transition_shapes"]``, :data:`SHAPES_KEY`), which the
trajectory generator reads (:mod:`hier_intent.inference.trajectory`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
from sklearn.base import BaseEstimator

from hier_intent.inference.trajectory import SHAPES_KEY
from hier_intent.navigation import NavigationModel

__all__ = ["TransitionShapes", "attach_shapes", "SHAPES_KEY", "SHAPES_VERSION"]

#: Version of the record's layout.
SHAPES_VERSION = 1


def _sorted_tracks(tracks: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flight codes (n,), times (n,) s and positions (n, 3) m sorted by flight and time."""
    need = ["flight_id", "t", "east_m", "north_m", "alt_m"]
    missing = [c for c in need if c not in tracks.columns]
    if missing:
        raise ValueError(f"tracks lack columns {missing}")
    r = tracks[need].sort_values(["flight_id", "t"], kind="stable")
    fl = pd.factorize(r["flight_id"].astype(str))[0]
    return fl, r["t"].to_numpy(float), r[["east_m", "north_m", "alt_m"]].to_numpy(float)


def _nearest_state(model: NavigationModel, P: np.ndarray, gate_sigma: float, chunk: int = 20000) -> np.ndarray:
    """(n,) index of the state each position is at (−1: none within the gate)."""
    mu, vh, vv = model.means, np.asarray(model.var_h, float), np.asarray(model.var_v, float)
    out = np.full(len(P), -1, np.int64)
    for c0 in range(0, len(P), chunk):
        p = P[c0:c0 + chunk]
        d2 = (((p[:, None, :2] - mu[None, :, :2]) ** 2).sum(-1) / vh[None, :]
              + (p[:, None, 2] - mu[None, :, 2]) ** 2 / vv[None, :])
        j = np.argmin(d2, axis=1)
        out[c0:c0 + chunk] = np.where(d2[np.arange(len(p)), j] <= gate_sigma ** 2, j, -1)
    return out


def _kinematics(fl, t, P):
    """Per report i (the step i → i + 1 of the same flight): V, ψ, ψ̇, ż and whether the step exists."""
    dt = np.diff(t)
    same = (fl[1:] == fl[:-1]) & (dt > 0)
    d = np.diff(P, axis=0)
    dt_s = np.where(same, dt, 1.0)
    V = np.hypot(d[:, 0], d[:, 1]) / dt_s
    psi = np.arctan2(d[:, 0], d[:, 1])
    dpsi = np.r_[np.angle(np.exp(1j * (psi[1:] - psi[:-1]))), 0.0]
    ok_turn = np.r_[same[1:] & same[:-1], False] & (V > 5.0) & (np.r_[V[1:], 0.0] > 5.0)
    rate = np.where(ok_turn, dpsi / dt_s, 0.0)
    vz = d[:, 2] / dt_s
    return same, V, psi, rate, np.where(ok_turn, dpsi, 0.0), vz


def _mean_sd(x: np.ndarray) -> list:
    """[mean row, sd row] over samples (rows) of (n, n_profile) values, NaN = no data in that
    fraction; a fraction without data → None (plain JSON)."""
    ok = np.isfinite(x)
    n = ok.sum(0)
    s1 = np.where(ok, x, 0.0).sum(0)
    mean = np.divide(s1, n, out=np.zeros(x.shape[1]), where=n > 0)
    var = np.divide(np.where(ok, (x - mean) ** 2, 0.0).sum(0), n, out=np.zeros(x.shape[1]), where=n > 0)
    return [[float(m) if k else None for m, k in zip(mean, n)], [float(v) if k else None for v, k in zip(np.sqrt(var), n)]]


class TransitionShapes(BaseEstimator):
    """Speed / turn-rate / climb-rate profiles per transition and speed / heading per state (module docstring).

    Parameters
    ----------
    gate_sigma : float
        A report is at its nearest state within this normalised distance (1).
    n_profile : int
        Profile points per transition (equal fractions of its duration).
    max_gap_s : float, s
        Largest gap between reports inside a transition.
    max_transit_s : float, s
        Longest transition kept.
    min_samples : int
        Transitions flown fewer times carry no shape (``transitions_`` omits them).

    Attributes
    ----------
    states_ : dict state index → {``n``, ``speed_mps`` [mean, sd], ``heading_deg`` [circular mean, circular sd]}
    transitions_ : dict (i, j) → {``n``, ``duration_s`` [mean, sd], ``speed_mps``, ``turn_rate_dps``,
        ``climb_rate_mps`` ((2, n_profile): mean row, sd row), ``turn_deg`` [mean, sd], ``max_abs_turn_deg``}
    n_transitions_ : int
        Flown transitions found.
    """

    def __init__(self, gate_sigma: float = 1.0, n_profile: int = 5, max_gap_s: float = 5.0,
                 max_transit_s: float = 600.0, min_samples: int = 5):
        self.gate_sigma = gate_sigma
        self.n_profile = n_profile
        self.max_gap_s = max_gap_s
        self.max_transit_s = max_transit_s
        self.min_samples = min_samples

    def fit(self, model: NavigationModel, tracks: pd.DataFrame) -> "TransitionShapes":
        """Learn the shapes of ``model``'s states and transitions from ``tracks``; returns self."""
        if not self.gate_sigma > 0 or int(self.n_profile) < 1 or int(self.min_samples) < 1:
            raise ValueError("need gate_sigma > 0, n_profile ≥ 1, min_samples ≥ 1")
        fl, t, P = _sorted_tracks(tracks)
        if len(t) < 3:
            raise ValueError("need at least 3 reports to learn transition shapes")
        at = _nearest_state(model, P, float(self.gate_sigma))
        same, V, psi, rate, dpsi, vz = _kinematics(fl, t, P)
        self.states_ = self._state_stats(at[:-1], V, psi, same)
        self.transitions_, self.n_transitions_ = self._transition_stats(fl, t, at, same, V, rate, dpsi, vz)
        self.n_states_ = int(model.n_states) if hasattr(model, "n_states") else len(model.states)
        return self

    def _state_stats(self, at, V, psi, same) -> dict:
        """Speed and heading distribution of the reports at each state (moving reports only for the heading)."""
        out = {}
        ok = same & (at >= 0)
        for s in np.unique(at[ok]):
            m = ok & (at == s)
            mv = m & (V > 5.0)
            z = np.exp(1j * psi[mv]).mean() if mv.any() else 0.0
            R = float(np.abs(z))  # ≤ 1 up to rounding (clipped below: identical headings give 1 + ε)
            out[int(s)] = {"n": int(m.sum()), "speed_mps": [float(V[m].mean()), float(V[m].std())],
                           "heading_deg": [float(np.degrees(np.angle(z)) % 360.0),
                                           float(np.degrees(np.sqrt(-2.0 * np.log(min(max(R, 1e-12), 1.0)))))]}
        return out

    def _visits(self, fl, t, at):
        """Consecutive visits (last report at a, first report at b) of different states, one flight, no long gap."""
        idx = np.flatnonzero(at >= 0)
        if len(idx) < 2:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        i0, i1 = idx[:-1], idx[1:]
        keep = (fl[i0] == fl[i1]) & (at[i0] != at[i1]) & (t[i1] - t[i0] <= float(self.max_transit_s))
        # no report at another state in between: consecutive in idx already; no data gap inside
        gap = np.r_[np.diff(t) > float(self.max_gap_s), False]
        cg = np.r_[0, np.cumsum(gap)]
        keep &= cg[i1] == cg[i0]
        return i0[keep], i1[keep]

    def _transition_stats(self, fl, t, at, same, V, rate, dpsi, vz):
        """The ``transitions_`` table: per (a, b) profiles of V, ψ̇, ż and the heading change."""
        i0, i1 = self._visits(fl, t, at)
        if not len(i0):
            return {}, 0
        # rows of each sample: the steps i0 … i1 − 1
        lens = i1 - i0
        sid = np.repeat(np.arange(len(i0)), lens)
        rows = np.concatenate([np.arange(a, b) for a, b in zip(i0, i1)])
        frac = (t[rows] - t[i0][sid]) / np.maximum(t[i1] - t[i0], 1e-9)[sid]
        nb = int(self.n_profile)
        bin_ = np.minimum((frac * nb).astype(np.int64), nb - 1)
        key = sid * nb + bin_
        cnt = np.bincount(key, minlength=len(i0) * nb).reshape(-1, nb)

        def prof(x):
            s = np.bincount(key, weights=x[rows], minlength=len(i0) * nb).reshape(-1, nb)
            return np.where(cnt > 0, s / np.maximum(cnt, 1), np.nan)

        pv, pr, pz = prof(V), prof(np.degrees(rate)), prof(vz)
        cum = np.degrees(np.bincount(sid, weights=dpsi[rows], minlength=len(i0)))
        dur = t[i1] - t[i0]
        pair = pd.DataFrame({"a": at[i0], "b": at[i1]})
        out = {}
        for (a, b), g in pair.groupby(["a", "b"]).groups.items():
            g = np.asarray(g)
            if len(g) < int(self.min_samples):
                continue
            ms = lambda x: _mean_sd(x[g])  # noqa: E731
            out[(int(a), int(b))] = {"n": int(len(g)), "duration_s": [float(dur[g].mean()), float(dur[g].std())],
                                     "speed_mps": ms(pv), "turn_rate_dps": ms(pr), "climb_rate_mps": ms(pz),
                                     "turn_deg": [float(cum[g].mean()), float(cum[g].std())],
                                     "max_abs_turn_deg": float(np.abs(cum[g]).max())}
        return out, int(len(i0))

    # ------------------------------------------------------------------ queries
    def max_turn_deg(self, a, b, default: float = np.inf) -> np.ndarray:
        """Largest |heading change| (°) flown on each transition a → b (arrays of state indices);
        ``default`` where the transition has no shape."""
        a, b = np.broadcast_arrays(np.asarray(a, np.int64), np.asarray(b, np.int64))
        tab = {k: v["max_abs_turn_deg"] for k, v in self.transitions_.items()}
        return np.array([tab.get((int(i), int(j)), default) for i, j in zip(a.ravel(), b.ravel())]).reshape(a.shape)

    def to_record(self) -> dict:
        """Plain-JSON record (module docstring), versioned."""
        return {"version": SHAPES_VERSION, "params": self.get_params(), "n_transitions": int(self.n_transitions_),
                "states": {str(k): v for k, v in self.states_.items()},
                "transitions": {f"{a}>{b}": v for (a, b), v in self.transitions_.items()}}

    @classmethod
    def from_record(cls, rec: dict) -> "TransitionShapes":
        """Inverse of :meth:`to_record` (ValueError for another version)."""
        if rec.get("version") != SHAPES_VERSION:
            raise ValueError(f"transition shapes record version {rec.get('version')!r}, expected {SHAPES_VERSION}")
        obj = cls(**rec["params"])
        obj.n_transitions_ = int(rec["n_transitions"])
        obj.states_ = {int(k): v for k, v in rec["states"].items()}
        obj.transitions_ = {tuple(int(x) for x in k.split(">")): v for k, v in rec["transitions"].items()}
        return obj


def attach_shapes(model: NavigationModel, shapes: TransitionShapes) -> NavigationModel:
    """A copy of ``model`` whose learner record holds the shapes (saved inside the model file)."""
    return replace(model, learner={**model.learner, SHAPES_KEY: shapes.to_record()})
