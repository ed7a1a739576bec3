"""What every scenario and study shares: metrics (:mod:`.metrics`), the one figure helper
(:mod:`.figures`), target poses (:mod:`.poses`), configuration records for
``metrics.json`` (:mod:`.records`) and the terminal progress bar (:mod:`.progress`). The
thesis's controller presets are in :mod:`drake_lmpc.presets`."""
