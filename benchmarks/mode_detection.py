"""Mode detection and IMM consistency: the thesis's Monte Carlo experiments (issue 3 item 5).

    python benchmarks/mode_detection.py [--quick | --smoke] [--json PATH] [--figures DIR] [--seed S]

A thin command line around :func:`hier_intent.learning.experiments.mode_detection.run_mode_detection` (the function
``hier-intent reproduce`` calls): turn detection vs turn rate (0.5–6 °/s, CV–CT–CV, 20 s phases) at
50 and 100 kt, climb/descent detection vs vertical speed (50–1,000 ft/min, CH–CD–CH), change-time
errors, steady-state false positive rates of the CUSUM detector vs the argmax criterion over
10,000 s runs (both planes), time to a false turn under longitudinal acceleration, horizontal
position s.d., NEES, and the IMM's errors with 1σ/3σ bounds on a simulated terminal flight
(thesis figs. 3-5 to 3-22). 200 runs per rate (``--quick``: 50, and 3,000 s steady runs;
``--smoke``: :data:`SMOKE_SIZES`, a few seconds, for tests/test_benchmark_scripts.py — every code
path runs, the figures mean nothing).

Prints a table; ``--json`` writes the docs/interfaces.md ``mode_detection`` and ``imm`` keys and the
details; ``--figures`` writes the PNG figures.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from hier_intent.jsonio import write_json
from hier_intent.learning.experiments.mode_detection import run_mode_detection
from hier_intent.learning.experiments.mode_detection_report import format_mode_detection_table

#: ``--smoke`` sizes (``sizes`` of :func:`run_mode_detection`): 12 runs at two turn rates and two
#: vertical speeds, one 400 s steady run per rate, 3 acceleration and NEES runs, the terminal flight.
SMOKE_SIZES = {"n_runs": 12, "turn_rates": (1.0, 3.0), "climb_rates": (100, 500), "steady_runs": 1,
               "steady_s": 400.0, "steady_turn_rates": (0.0, 2.0), "steady_climb_rates": (0, 150, 300),
               "accel_runs": 3, "nees_runs": 3, "nees_s": 450.0, "terminal": True}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="a run of a minute or two")
    size.add_argument("--smoke", action="store_true", help="the smallest run (seconds; tests)")
    ap.add_argument("--json", type=str, default=None, help="write the results here")
    ap.add_argument("--figures", type=str, default=None, help="write the PNG figures into this directory")
    ap.add_argument("--seed", type=int, default=2014)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    res = run_mode_detection(np.random.default_rng(a.seed), quick=a.quick or a.smoke, figures_dir=a.figures,
                             sizes=SMOKE_SIZES if a.smoke else None)
    res["wall_time_s"] = time.perf_counter() - t0
    res["seed"] = a.seed
    res["size"] = "smoke" if a.smoke else "quick" if a.quick else "full"
    print(format_mode_detection_table(res))
    print(f"({res['wall_time_s']:.0f} s)")
    if a.figures:
        print(f"figures in {a.figures}: {', '.join(res['figures'])}")
    if a.json:
        write_json(a.json, res, indent=2)
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
