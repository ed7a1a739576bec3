"""Output folders that hold either the previous complete run or the new one, never a mix.

``with staged_output(out, "moving-target") as tmp:`` checks before anything runs that
``out`` can take the run (a ``ResultsError`` names the problem: not a directory, not
writable, holding files that are not a drake-lmpc run, or another scenario's run), gives
a fresh folder beside ``out`` to write into, and moves it into place when the block ends
without an exception; otherwise (an error, an interrupt) it is removed and ``out`` keeps
what it had. A run is recognised by its ``metrics.json``, whose ``"run"`` entry names the
scenario (or study) that wrote it.

The swap is two renames in ``out``'s parent: the previous run moves aside, the new one in,
the previous one is deleted. A process killed between the renames leaves the previous run
in ``.NAME.old-PID`` beside ``out``.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["ResultsError", "previous_run", "staged_output"]


class ResultsError(RuntimeError):
    """An output folder that cannot take a run."""


def previous_run(out: Path) -> str | None:
    """The scenario or study name of the drake-lmpc run in ``out``, or None if ``out`` holds
    no such run (missing or unreadable ``metrics.json``, or no ``run.scenario`` in it)."""
    try:
        run = json.loads((out / "metrics.json").read_text()).get("run", {})
    except (OSError, ValueError, AttributeError):
        return None
    name = run.get("scenario") if isinstance(run, dict) else None
    return name if isinstance(name, str) else None


def _check(out: Path, name: str) -> None:
    if out.exists() and not out.is_dir():
        raise ResultsError(f"{out}: exists and is not a directory")
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ResultsError(f"{out}: cannot create its parent folder ({e.strerror})") from None
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ResultsError(f"{out}: its parent folder {parent} is not writable")
    if not out.exists() or not any(out.iterdir()):
        if out.exists() and not os.access(out, os.W_OK | os.X_OK):
            raise ResultsError(f"{out}: not writable")
        return
    before = previous_run(out)
    if before is None:
        raise ResultsError(
            f"{out}: holds files that are not a drake-lmpc run; choose a new or empty folder"
        )
    if before != name:
        raise ResultsError(
            f"{out}: holds a run of {before!r}, not {name!r}; choose another folder or remove "
            "it (runs of different scenarios are never mixed)"
        )
    for path in (out, *out.rglob("*")):
        if path.is_dir() and not os.access(path, os.W_OK | os.X_OK):
            raise ResultsError(f"{out}: the previous run in it cannot be replaced ({path} is "
                               "not writable)")


@contextmanager
def staged_output(out, name: str) -> Iterator[Path]:
    """See the module doc. ``name``: the scenario or study that writes the run."""
    out = Path(out).resolve()
    _check(out, name)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        yield staging
        old = None
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.rename(out, old)
        os.rename(staging, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
