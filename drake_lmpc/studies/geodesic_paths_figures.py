"""Fig 3.3 of the geodesic study (§3.3): two paths in SE(3) and their images in two lifts."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drake_lmpc.experiments.figures import canvas

__all__ = ["plot_fig_3_3"]

_STYLE = {
    "geodesic": ("tab:red", "geodesic X_i exp(α δ) (3.44)"),
    "identity_line": ("goldenrod", "straight line in log(X): exp((1−α) ξ_i + α ξ_t)"),
}


def _plane(xi, other):
    """Coordinates of ``xi`` in the plane of its chord and of ``other``'s farthest point
    from that chord: (along the chord, across it)."""
    a, d = xi[0], xi[-1] - xi[0]
    u = d / np.linalg.norm(d)
    off = other - a
    perp = off - np.outer(off @ u, u)
    w = perp[np.argmax(np.linalg.norm(perp, axis=1))]
    w = w / max(np.linalg.norm(w), 1e-300)
    return (xi - a) @ u, (xi - a) @ w


def plot_fig_3_3(path: Path, alphas, found: dict, images: dict, lifts: dict) -> None:
    """(a) both paths, the frame's x axis (its "red axis") drawn at steps along them;
    (b, c) their images in the lift at the target and at the current pose, in the plane
    of the chord and of the straight line's largest bend."""
    fig = canvas((15, 4.8))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    every = max(1, len(alphas) // 12)
    for name, poses in found.items():
        colour, label = _STYLE[name]
        p = poses[:, :3, 3]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=colour, lw=1.5, label=label)
        k = np.arange(0, len(poses), every)
        x_axis = poses[k, :3, 0] * 0.06
        ax.quiver(p[k, 0], p[k, 1], p[k, 2], x_axis[:, 0], x_axis[:, 1], x_axis[:, 2],
                  color=colour, lw=0.9)  # fmt: skip
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title("(a) the paths, the frame's x axis along them", fontsize=10, loc="left")
    ax.legend(fontsize=7, loc="upper left")
    for col, lift in enumerate(lifts, start=2):
        a2 = fig.add_subplot(1, 3, col)
        line = images[("identity_line", lift)]
        for name in found:
            xi = images[(name, lift)]
            colour, label = _STYLE[name]
            x, y = _plane(xi, line)  # both share the chord: the same ends
            a2.plot(x, y, color=colour, lw=1.5, label=label)
            a2.plot(x[[0, -1]], y[[0, -1]], "o", color=colour, ms=4)
        a2.set_xlabel("along the chord of the lifted geodesic")
        a2.set_ylabel("across it")
        a2.set_title(f"({'bc'[col - 2]}) lifted at the {lift}", fontsize=10, loc="left")
        a2.grid(alpha=0.3)
        a2.set_aspect("equal", adjustable="datalim")
    fig.suptitle("Fig 3.3: the geodesic is a straight line in both lifts; the straight line "
                 "of the identity's tangent space is not")  # fmt: skip
    fig.savefig(path, dpi=100)
