"""Prediction without navigation intent (thesis §5.4.1): the two propagation baselines.

* :func:`state_only` — straight-line propagation of the current estimated velocity, x(t) = x̂ + v̂ t
  (3-D; the thesis's "state propagation").
* :func:`mode_only` — propagation of the current maneuver (the thesis's "mode propagation",
  eqs. 5.35–5.37): constant speed V, the current turn rate ψ̇ when the estimated horizontal
  mode is CT (0 in CV) on a Dubins arc, and the current vertical speed ż when the vertical mode
  is CD (0 in CH). The arc is integrated exactly:
  ξ(t) = ξ₀ + V t sin(ψ₀ + ψ̇t/2) sinc(ψ̇t/2), η(t) = η₀ + V t cos(ψ₀ + ψ̇t/2) sinc(ψ̇t/2),
  which tends to the straight line as ψ̇ → 0.

The unlearned navigation model built from the FAA recommended traffic pattern (the thesis's
"no learning" comparison) is :func:`hier_intent.faa_pattern.faa_pattern_model`; it runs through
the same intent path as a learned model.
"""

from __future__ import annotations

import numpy as np

from hier_intent.dynamics import turn_arc
from hier_intent.model import HorizontalMode, VerticalMode

from .matching import Kinematics

__all__ = ["state_only", "mode_only", "NO_INTENT_WINDOW_S"]

#: Prediction window of the propagation baselines in the thesis (§5.4.1: 40 s, like TCAS/TSAA).
NO_INTENT_WINDOW_S = 40.0


def state_only(kin: Kinematics, t) -> np.ndarray:
    """Straight-line propagation of the current velocity.

    Parameters
    ----------
    kin : Kinematics
        N aircraft.
    t : (Q,) s
        Look-ahead times.

    Returns
    -------
    (N, Q, 3) m
    """
    t = np.atleast_1d(np.asarray(t, float))
    return kin.position[:, None, :] + kin.velocity[:, None, :] * t[None, :, None]


def mode_only(kin: Kinematics, t) -> np.ndarray:
    """Propagation of the current turn rate and vertical speed (eqs. 5.35–5.37, exact Dubins arcs).

    Parameters
    ----------
    kin : Kinematics
    t : (Q,) s

    Returns
    -------
    (N, Q, 3) m
    """
    t = np.atleast_1d(np.asarray(t, float))
    w = np.where(kin.mode_h == HorizontalMode.CT, kin.turn_rate, 0.0)[:, None]
    vz = np.where(kin.mode_v == VerticalMode.CD, kin.velocity[:, 2], 0.0)[:, None]
    de, dn = turn_arc(kin.speed[:, None], kin.heading[:, None], w, t[None, :])
    east = kin.position[:, 0, None] + de
    north = kin.position[:, 1, None] + dn
    up = kin.position[:, 2, None] + vz * t[None, :]
    return np.stack([east, north, up], axis=-1)
