"""Closed-loop experiments of the thesis, run on the Drake cascade (:mod:`drake_lmpc.diagram`).

- :mod:`drake_lmpc.scenarios.moving_target`: the chapter-4 experiment (§4.4, Figs 4.4–4.6):
  the Panda reaches a static brick, a slowly moving brick and a brick moved by an
  operator who also holds the robot for 2 s.

Each scenario is a plain function that builds the cascade, simulates it, writes its files
(``metrics.json``, figures) and returns the metrics; ``drake-lmpc run NAME`` runs it.
"""
