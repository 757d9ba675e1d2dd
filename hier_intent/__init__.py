"""hier-intent: pilot intent and trajectory prediction near uncontrolled airports from ADS-B.

A reimplementation (and extension) of C. D. Lowe, *Predicting Pilot Intent and Aircraft
Trajectory in Uncontrolled Airspace*, MIT S.M. thesis, 2014.

Packages: ``hier_intent`` (the model: types, units, frames, dynamics, measurement model,
simulator, data I/O), ``inference`` (estimation, change points, intent inference, prediction)
and ``learning`` (clustering, Baum–Welch, Pyro fitting). Imports flow one way:
``hier_intent`` ← ``inference`` ← ``learning``.
"""

__version__ = "0.1.0"
PROJECT = "hier-intent"
