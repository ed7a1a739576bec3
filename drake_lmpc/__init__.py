"""drake-lmpc: linear MPC on SE(3) for collaborative robots, on the Drake systems framework."""

__version__ = "0.1.0"
