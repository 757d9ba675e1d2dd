"""``hier_intent.learning.experiments``: the experiments, apart from the library.

What runs the library to measure it, and what draws and writes the results:

* :mod:`.reproduce` — ``hier-intent reproduce`` / ``evaluate``: the thesis's experiments end to end;
* :mod:`.evaluation` — scoring classification, prediction and search against simulated truth;
* :mod:`.mode_detection` — the estimator's Monte Carlo scenarios (turn, climb, steady flight), and
  :mod:`.mode_detection_report` its figures and table;
* :mod:`.trajair` (the command and pipeline), :mod:`.trajair_labels` (reading a split, noise,
  runway in use, labels), :mod:`.trajair_protocol` (the TrajAirNet protocol),
  :mod:`.trajair_predict` (best-of-K path sets), :mod:`.trajair_report` (figures, markdown);
* :mod:`.compare_inference` — exact vs approximate vs deterministic inference on the DBN;
* :mod:`.behavior_comparison` — the Pyro behavior classifier against the thesis threshold (ROC);
* :mod:`.report` — figures and the markdown report of ``reproduce``;
* :mod:`.commands` — ``simulate``, ``plot``, ``learn``, ``predict`` (all commands are registered
  through the ``hier_intent.commands`` entry points).

The library (:mod:`hier_intent`, :mod:`hier_intent.inference`, :mod:`hier_intent.learning`) never
imports this package.
"""

PROJECT = "hier-intent"
