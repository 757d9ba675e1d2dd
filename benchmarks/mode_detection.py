"""Mode detection and IMM consistency: the thesis's Monte Carlo experiments (issue 3 item 5).

    python benchmarks/mode_detection.py [--quick] [--json PATH] [--figures DIR] [--seed S]

A thin command line around :func:`hier_intent.learning.experiments.mode_detection.run_mode_detection` (the function
``hier-intent reproduce`` calls): turn detection vs turn rate (0.5–6 °/s, CV–CT–CV, 20 s phases) at
50 and 100 kt, climb/descent detection vs vertical speed (50–1,000 ft/min, CH–CD–CH), change-time
errors, steady-state false positive rates of the CUSUM detector vs the argmax criterion over
10,000 s runs (both planes), time to a false turn under longitudinal acceleration, horizontal
position s.d., NEES, and the IMM's errors with 1σ/3σ bounds on a simulated terminal flight
(thesis figs. 3-5 to 3-22). 200 runs per rate (``--quick``: 50, and 3,000 s steady runs).

Prints a table; ``--json`` writes the INTERFACES.md ``mode_detection`` and ``imm`` keys and the
details; ``--figures`` writes the PNG figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from hier_intent.learning.experiments.mode_detection import format_mode_detection_table, run_mode_detection


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a run of a minute or two")
    ap.add_argument("--json", type=str, default=None, help="write the results here")
    ap.add_argument("--figures", type=str, default=None, help="write the PNG figures into this directory")
    ap.add_argument("--seed", type=int, default=2014)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    res = run_mode_detection(np.random.default_rng(a.seed), quick=a.quick, figures_dir=a.figures)
    res["wall_time_s"] = time.perf_counter() - t0
    res["seed"] = a.seed
    print(format_mode_detection_table(res))
    print(f"({res['wall_time_s']:.0f} s)")
    if a.figures:
        print(f"figures in {a.figures}: {', '.join(res['figures'])}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2, default=_json_default)
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
