"""The terminal progress bar of a run (stderr): in place on a terminal, a line per 10 %
otherwise (logs, CI)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

__all__ = ["text_progress"]


def text_progress(total: float, stream=None, width: int = 30) -> Callable[[float], None]:
    """A ``simulate(progress=...)`` callback drawing a text bar on ``stream`` (stderr):
    redrawn in place on a terminal at most 5 times a second, one line per 10 % otherwise."""
    stream = sys.stderr if stream is None else stream
    tty = hasattr(stream, "isatty") and stream.isatty()
    started = time.perf_counter()
    state = {"shown": -1.0, "decile": -1}

    def show(t: float) -> None:
        now = time.perf_counter()
        frac = min(max(t / total, 0.0), 1.0) if total > 0 else 1.0
        done = frac >= 1.0
        if tty:
            if not done and now - state["shown"] < 0.2:
                return
        elif int(10 * frac) == state["decile"] and not done:
            return
        state["shown"], state["decile"] = now, int(10 * frac)
        n = int(round(width * frac))
        bar = "#" * n + "." * (width - n)
        line = f"[{bar}] {t:6.2f}/{total:.2f} s simulated, {now - started:6.1f} s wall"
        if tty:
            stream.write("\r" + line + ("\n" if done else ""))
        elif state.get("last_line") != line:
            stream.write(line + "\n")
            state["last_line"] = line
        stream.flush()

    return show
