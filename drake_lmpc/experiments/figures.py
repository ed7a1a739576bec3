"""The one figure helper: a constrained-layout Matplotlib figure on the Agg canvas, so
that writing a figure never touches pyplot's global backend (headless runs, tests)."""

from __future__ import annotations

__all__ = ["XYZ_COLORS", "canvas", "figure", "label_target_errors"]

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


def label_target_errors(ax_position, ax_orientation) -> None:
    """Label the two target-error panels of a ch. 5 figure, (c) position (5.83) and
    (d) orientation (5.84), the time axis below the second."""
    ax_position.set_ylabel("position error [mm]")
    ax_orientation.set_ylabel("orientation error [rad]")
    ax_position.set_title("(c) target position error (5.83)", fontsize=10, loc="left")
    ax_orientation.set_title("(d) target orientation error (5.84)", fontsize=10, loc="left")
    ax_orientation.set_xlabel("time [s]")
