"""How much the traffic's predictability depends on the assumed behavior probabilities.

The thesis gives no probabilities for its operations database (docs/simulator.md: "assumed: the
thesis gives none"), so a missed absolute bound (thesis §6.1.3: RMS < 1 NM at 200 s, < 2 NM at
300 s) is read against them: each probability of
:class:`hier_intent.simulator.operations.OperationMix` is scaled by 0.5 and by 1.5 in turn (a weight
of a categorical choice is scaled and the others renormalised), airport operations are simulated
with the same seeds, and the analog forecast from the true state
(:func:`hier_intent.learning.analog.predictability_bound`) is scored at 200 and 300 s. The
probabilities are never tuned: this only measures the sensitivity.

``python -m hier_intent.learning.experiments.sensitivity --out FILE.json [--traffic thesis|windy]
[--train N] [--test N] [--seed S]`` prints the table and writes it as JSON.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import fields, replace

import numpy as np

from hier_intent.jsonio import write_json

__all__ = ["scaled_mixes", "behaviour_sensitivity", "main"]

log = logging.getLogger(__name__)


def _scaled_weights(w, i: int, factor: float) -> tuple:
    """Weights ``w`` with entry ``i`` scaled by ``factor`` (capped so it stays ≤ 1) and the others renormalised."""
    w = np.asarray(w, float)
    wi = min(w[i] * factor, 1.0)
    rest = w.sum() - w[i]
    out = w * ((1.0 - wi) / rest) if rest > 0 else np.zeros_like(w)
    out[i] = wi
    return tuple(float(v) for v in out)


def scaled_mixes(base=None, factors=(0.5, 1.5)) -> dict:
    """Every one-at-a-time scaling of the behavior probabilities of ``base`` (an ``OperationMix``).

    Returns
    -------
    dict
        ``{"<name>[<entry>] x<factor>": OperationMix}`` for the probabilities ``p_departure``,
        ``p_circuit`` (capped at 1) and each entry of the weight tuples.
    """
    from hier_intent.simulator.operations import APPROACH_ENDS, ARRIVALS, DEPARTURES, OperationMix

    base = OperationMix() if base is None else base
    names = {"arrival_weights": ARRIVALS, "approach_end_weights": APPROACH_ENDS, "departure_weights": DEPARTURES}
    out = {}
    for f in fields(base):
        v = getattr(base, f.name)
        for x in factors:
            if f.name in ("p_departure", "p_circuit"):
                out[f"{f.name} x{x:g}"] = replace(base, **{f.name: float(min(v * x, 1.0))})
            elif f.name in names:
                for i, b in enumerate(names[f.name]):
                    out[f"{f.name}[{b}] x{x:g}"] = replace(base, **{f.name: _scaled_weights(v, i, x)})
    return out


def _bound(airport, mix, traffic: str, n_train: int, n_test: int, seed: int) -> dict:
    """The analog bound on ``n_train`` / ``n_test`` operations simulated with ``mix`` (same seeds for every mix)."""
    from hier_intent.learning.analog import predictability_bound
    from hier_intent.simulator.core import simulate_operations
    from hier_intent.simulator.traffic import traffic_settings
    from hier_intent.simulator.trajectory import truth_frame

    tr = traffic_settings(traffic, airport)
    kw = dict(settings=tr.settings, mix=mix, displacement=tr.displacement, pilot_model=tr.pilot_model,
              wind_model=tr.wind_model, wind=tr.wind, runway=tr.runway)
    ss_train, ss_test = np.random.SeedSequence(seed).spawn(2)
    train = truth_frame(simulate_operations(airport, n_train, np.random.default_rng(ss_train), id_prefix="tr", **kw))
    test = truth_frame(simulate_operations(airport, n_test, np.random.default_rng(ss_test), id_prefix="te", **kw))
    b = predictability_bound(train, test, lookahead_s=(200.0, 300.0), stride=10)
    return {"analog_true_m": b["rms_analog_m"], "state_only_true_m": b["rms_state_only_true_m"],
            "n_reports": b["n_reports"]}


def behaviour_sensitivity(traffic: str = "thesis", n_train: int = 150, n_test: int = 100, seed: int = 2014) -> dict:
    """The analog bound at 200 / 300 s for the assumed mix and every ±50 % scaling (module docstring).

    Returns
    -------
    dict
        ``lookahead_s``, ``traffic``, sizes, ``seed``, ``base`` and ``scaled`` {name: result}
        (``analog_true_m``, ``state_only_true_m``, ``n_reports`` per look-ahead), ``range_m``
        (min and max of the analog over the scalings, per look-ahead).
    """
    from hier_intent.airports import load_airport
    from hier_intent.simulator.operations import OperationMix

    airport = load_airport("thesis")
    base = _bound(airport, OperationMix(), traffic, n_train, n_test, seed)
    scaled = {}
    for name, mix in scaled_mixes().items():
        scaled[name] = _bound(airport, mix, traffic, n_train, n_test, seed)
        log.info("%s: %s", name, scaled[name]["analog_true_m"])
    an = np.array([v["analog_true_m"] for v in scaled.values()], float)
    return {"lookahead_s": [200.0, 300.0], "traffic": traffic, "n_train_ops": n_train, "n_test_ops": n_test,
            "seed": seed, "base": base, "scaled": scaled,
            "range_m": {"min": [float(v) for v in an.min(axis=0)], "max": [float(v) for v in an.max(axis=0)]}}


def main(argv=None) -> int:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output JSON")
    ap.add_argument("--traffic", default="thesis", choices=("thesis", "windy"))
    ap.add_argument("--train", type=int, default=150, help="training operations (default 150, the small size)")
    ap.add_argument("--test", type=int, default=100, help="test operations (default 100)")
    ap.add_argument("--seed", type=int, default=2014)
    a = ap.parse_args(argv)
    res = behaviour_sensitivity(a.traffic, a.train, a.test, a.seed)
    write_json(a.out, res)
    b = res["base"]["analog_true_m"]
    print(f"assumed mix: analog (true state) {b[0]:,.0f} m at 200 s, {b[1]:,.0f} m at 300 s")
    for name, v in res["scaled"].items():
        print(f"{name:40s} {v['analog_true_m'][0]:8,.0f} {v['analog_true_m'][1]:8,.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
