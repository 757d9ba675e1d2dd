"""Context priors in the streaming tracker (issue #16; :mod:`hier_intent.priors`).

:class:`~hier_intent.inference.tracker.IntentTracker` keeps each aircraft's destination
log-weights w_eff(x) (:func:`hier_intent.dbn.context_state_log_weights`: the prior's state tilt
w(x) and its goal tilt v(x) as an h-transform of the chain, as in the DBN) from the update or
the call that gave the aircraft's context features, and uses them at every later update of that
aircraft:

* P(s(1)) of eq. 5.17 / 5.27 becomes ∝ P(s(1)) e^{w_eff} (:func:`tilt_next_state`): the tilt is a
  prior on the next navigation state;
* the path searches run on the aircraft's tilted chain P_x (``log_w`` of
  :func:`hier_intent.inference.search.search_paths`).

An aircraft without context, or whose tilt is zero, is inferred exactly as without a prior. The
threshold classifier (algs. 3–4) has no behaviour prior, so u(x) is not used by the tracker, and
the forward filter of the previous state (eq. 5.5) keeps the context-free chain.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from hier_intent.context import ContextEncoder
from hier_intent.dbn import context_state_log_weights, flight_context_rows
from hier_intent.priors import ContextPrior, NoContext, model_context_prior, tilt_rows

__all__ = ["ContextTilts", "tracker_prior", "report_context", "tilt_next_state"]


def tracker_prior(model) -> ContextPrior | None:
    """The context prior a navigation model file carries (:func:`hier_intent.priors.model_context_prior`),
    or None when it records none (or :class:`~hier_intent.priors.NoContext`): the context-free tracker."""
    prior, _ = model_context_prior(model)
    return None if isinstance(prior, NoContext) else prior


def report_context(reports: pd.DataFrame, prior: ContextPrior, encoder: dict | None = None) -> pd.DataFrame:
    """Per-flight context features of a reports table (first value per flight).

    With ``encoder`` (the record a model file keeps beside its prior,
    :meth:`hier_intent.context.ContextEncoder.to_dict`) the features are encoded from the reports'
    raw columns (wind ``wind_east_mps``, UTC ``t``, ``runway``, …) as at learning time; without
    one they are read from columns named as the prior's features.

    Returns
    -------
    DataFrame indexed by flight id, columns ``prior.feature_names``.

    Raises
    ------
    ValueError
        One line naming the columns the prior needs and the reports lack, or a flight whose
        feature is missing (NaN) in its first report.
    """
    names = list(prior.feature_names)
    if encoder is not None:
        frame = ContextEncoder.from_dict(encoder).transform(reports, per="flight").to_frame()
        frame.index = frame.index.astype(str)
        lacking = [c for c in names if c not in frame.columns]
        if lacking:
            raise ValueError(f"the model's context encoder gives no feature(s) {', '.join(lacking)} its prior reads")
        return frame[names].astype(float)
    missing = [c for c in names if c not in reports.columns]
    if missing:
        raise ValueError(f"the context prior needs report column(s) {', '.join(missing)} that the reports lack; "
                         f"add them or pass context=")
    X = reports.groupby(reports["flight_id"].astype(str), sort=False)[names].first()
    bad = X.index[~np.isfinite(X.to_numpy(float)).all(axis=1)]
    if len(bad):
        raise ValueError(f"context column(s) {', '.join(names)} missing (NaN) for {len(bad)} flight(s), "
                         f"e.g. {list(bad[:3])}")
    return X.astype(float)


def tilt_next_state(p_next, log_w) -> np.ndarray:
    """P(s(1)) ∝ P(s(1)) e^{w}, per aircraft, (B, S) (:func:`hier_intent.priors.tilt_rows` with each
    aircraft's P(s(1)) as its row; an all-zero row stays zero)."""
    p = np.asarray(p_next, float)
    return tilt_rows(p, np.arange(p.shape[0]), log_w)


class ContextTilts:
    """The tilts w(x) of the aircraft that have one, by flight id (:class:`IntentTracker`'s store).

    Parameters
    ----------
    prior : ContextPrior
    P : (S, S)
        The tracker's transitions (:attr:`ModelArrays.P`).
    goals : (G,) int
        Its goal states (:attr:`ModelArrays.goals`).
    """

    def __init__(self, prior: ContextPrior, P, goals):
        if not isinstance(prior, ContextPrior):
            raise ValueError(f"prior must be a ContextPrior, got {type(prior).__name__}")
        S, G = np.shape(P)[0], len(goals)
        if prior.n_states != S or prior.n_goals not in (0, G):
            raise ValueError(f"the context prior is for S={prior.n_states}, G={prior.n_goals}; "
                             f"the model has S={S}, G={G}")
        self.prior = prior
        self.P, self.goals = np.asarray(P, float), np.asarray(goals, np.int64)
        self._w: dict = {}

    def __len__(self) -> int:
        return len(self._w)

    def set(self, flight_ids, context) -> None:
        """Store the tilts of ``flight_ids`` from their context: an (B, F) array (or one (F,) row
        for all), or a per-flight context (:func:`hier_intent.dbn.flight_context_rows`)."""
        ids = [str(f) for f in flight_ids]
        X = np.asarray(context, float) if isinstance(context, (np.ndarray, list, tuple)) else None
        if X is not None and X.ndim == 1:
            X = np.broadcast_to(X, (len(ids), X.shape[0]))
        X = flight_context_rows(context if X is None else X, ids, self.prior.feature_names)
        X = self.prior.check_features(X, "tracker context")
        w = context_state_log_weights(self.P, self.goals if self.prior.n_goals else [], self.prior, X)
        for f, row in zip(ids, w, strict=True):
            if np.any(row):
                self._w[f] = row
            else:
                self._w.pop(f, None)  # a zero tilt: the context-free model exactly

    def get(self, flight_ids) -> dict:
        """Id → stored tilt for the ids that have one."""
        return {str(f): self._w[str(f)] for f in flight_ids if str(f) in self._w}

    def restore(self, saved: dict) -> None:
        """Put back tilts saved by :meth:`get` (an aircraft restarted at a new clock keeps its context)."""
        self._w.update(saved)

    def pop(self, flight_ids) -> None:
        for f in flight_ids:
            self._w.pop(str(f), None)

    def log_w(self, flight_ids):
        """(B, S) tilts of an update's aircraft (zero rows without one), or None when none has a tilt."""
        if not self._w:
            return None
        rows = [self._w.get(str(f)) for f in flight_ids]
        if all(r is None for r in rows):
            return None
        S = self.prior.n_states
        return np.stack([np.zeros(S) if r is None else r for r in rows])
