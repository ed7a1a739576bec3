"""The one figure helper: a constrained-layout Matplotlib figure on the Agg canvas, so
that writing a figure never touches pyplot's global backend (headless runs, tests)."""

from __future__ import annotations

__all__ = ["XYZ_COLORS", "canvas", "figure"]

XYZ_COLORS = ("tab:red", "tab:green", "tab:blue")  # x, y, z, as in the thesis's figures


def canvas(size: tuple[float, float]):
    """An empty figure of ``size`` inches, for axes of one's own (3-D ones, say)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure(nrows: int, ncols: int, size: tuple[float, float], sharex: bool = False):
    """``(fig, axes)`` with ``axes`` always 2-D (nrows × ncols)."""
    fig = canvas(size)
    return fig, fig.subplots(nrows, ncols, squeeze=False, sharex=sharex)
