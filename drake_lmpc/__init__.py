"""drake-lmpc: linear MPC on SE(3) for collaborative robots, on the Drake systems framework."""

from pathlib import Path

__version__ = "0.1.0"

#: The folder holding this ``drake_lmpc`` package: the working directory for the
#: ``python -m drake_lmpc.cli ...`` programs a run starts (a hub, a simulated driver), so
#: that they import this same copy. ``-m`` puts the working directory first on the path: a
#: program started in a source checkout with the package installed elsewhere would run the
#: checkout, with a cache of compiled functions of its own, cold.
PACKAGE_ROOT = str(Path(__file__).resolve().parent.parent)
