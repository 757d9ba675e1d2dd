"""``hier_intent.learning.experiments``: the experiments, apart from the library.

What runs the library to measure it, and what draws and writes the results:

* :mod:`.reproduce` — ``hier-intent reproduce`` / ``evaluate``: the thesis's experiments end to end;
* :mod:`.evaluation` — scoring classification, prediction and search against simulated truth;
* :mod:`.mode_detection` — the estimator's Monte Carlo scenarios (turn, climb, steady flight);
* :mod:`.trajair`, :mod:`.trajair_predict` — the TrajAirNet protocol on real ADS-B;
* :mod:`.compare_inference` — exact vs approximate vs deterministic inference on the DBN;
* :mod:`.report` — figures and the markdown report;
* :mod:`.commands` — ``simulate``, ``plot``, ``learn``, ``predict`` (all commands are registered
  through the ``hier_intent.commands`` entry points).

The library (:mod:`hier_intent`, :mod:`hier_intent.inference`, :mod:`hier_intent.learning`) never
imports this package.
"""

PROJECT = "hier-intent"
