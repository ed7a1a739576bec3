"""Many runs of one function, each into its own folder, on this machine's cores.

:func:`run_sweep` calls ``fn(out_dir, item)`` for every item, ``jobs`` at a time in fresh
worker processes (``spawn``: a Drake process is not forked), and returns the results in
the items' order, whichever finished first. Run ``i`` writes into ``out/runs/NNN`` only,
so no two runs share a file; a run that raises fails the sweep with its index and item
named, after the others have finished.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

__all__ = ["SweepError", "default_jobs", "run_dir", "run_sweep"]


class SweepError(RuntimeError):
    """A run of the sweep raised."""


def default_jobs() -> int:
    """One worker a core this process may use."""
    if hasattr(os, "sched_getaffinity"):
        return max(len(os.sched_getaffinity(0)), 1)
    return os.cpu_count() or 1


def run_dir(out: Path, index: int) -> Path:
    """The folder of run ``index``: ``out/runs/NNN``."""
    return Path(out) / "runs" / f"{index:03d}"


def run_sweep(fn: Callable, items: Sequence, out, jobs: int = 1,
              progress: Callable[[int, int], None] | None = None) -> list:  # fmt: skip
    """``[fn(run_dir(out, i), item) for i, item in enumerate(items)]``, ``jobs`` at a time
    (1: in this process). ``fn`` must be importable by name (a module-level function);
    ``progress(done, total)`` is called as runs finish."""
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    dirs = [run_dir(out, i) for i in range(len(items))]
    results: list = [None] * len(items)
    errors = []
    if jobs == 1 or len(items) <= 1:
        for i, item in enumerate(items):
            results[i] = fn(dirs[i], item)
            if progress is not None:
                progress(i + 1, len(items))
        return results
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(jobs, len(items)), mp_context=context) as pool:
        futures = {pool.submit(fn, dirs[i], item): i for i, item in enumerate(items)}
        done = 0
        for future in as_completed(futures):
            i = futures[future]
            try:
                results[i] = future.result()
            except Exception as e:  # noqa: BLE001 (reported with its run below)
                errors.append((i, e))
            done += 1
            if progress is not None:
                progress(done, len(items))
    if errors:
        i, e = min(errors, key=lambda x: x[0])
        raise SweepError(f"run {i} ({items[i]!r}) failed: {type(e).__name__}: {e}") from e
    return results
