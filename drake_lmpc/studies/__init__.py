"""Numerical studies that reproduce the thesis's tables and figures.

- :mod:`drake_lmpc.studies.me2`: linear pose propagation in a horizon with the ME2
  truncation of dlog (chapter 2, section 2.5, Table 2.1, Figs 2.9–2.11);
- :mod:`drake_lmpc.studies.time_optimality`: the re-planning MPCs against ruckig's
  time-optimal profiles, 1-DoF (Fig 3.7) and on 6-DoF pose targets;
- :mod:`drake_lmpc.studies.geodesic_paths`: the geodesic and the straight line in log(X)
  through the ch. 3 and ch. 4 lifts (Fig 3.3);
- :mod:`drake_lmpc.studies.bound_step`: successive horizons while the twist bound steps
  down and up mid-motion (Fig 4.3);
- :mod:`drake_lmpc.studies.position_polytopes`: one position-MPC horizon under zonotope
  and polyhedral constraints (Figs 5.5–5.7);
- :mod:`drake_lmpc.studies.capacity_polytopes`: the twist capacity and the reachable set
  drawn at two configurations (Figs 5.3–5.4);
- :mod:`drake_lmpc.studies.viable_sets`: the plain and the viable joint sets on one
  motion into a joint bound (§5.5);
- :mod:`drake_lmpc.studies.smooth_stopping`: jerk-bounded stops (App. E, Figs 5.17–5.21,
  Table 5.6) against ruckig's;
- :mod:`drake_lmpc.studies.robustness`: moving-target over seeded draws of the lab robot.

Each study is a plain function that computes, writes its files (``metrics.json``, a
markdown table, figures) and returns the metrics; ``drake-lmpc study NAME`` runs it.
"""
