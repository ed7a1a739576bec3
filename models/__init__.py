"""Scene files (table, target brick, human proxy) installed as ``drake_lmpc.models``."""
