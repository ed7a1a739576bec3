"""Figs 5.3 and 5.4 of the capacity-polytopes study (§5.2): 3-D polytopes at two poses."""

from __future__ import annotations

from pathlib import Path

from drake_lmpc.experiments.figures import XYZ_COLORS, canvas

__all__ = ["plot_sets"]

_TITLES = {"twist": ("P_{ṗ|q̇} × Δt (5.8) [m]", "P_{ω|q̇} × Δt [rad]"),
           "reachable": ("P_{p|Q}, J × 0.15 (5.21) [m]", "rotational part [rad]")}  # fmt: skip
_COLOURS = {"twist": "tab:blue", "reachable": "tab:green"}


def plot_sets(path: Path, figure_name: str, kind: str, sets: dict) -> None:
    """A column per configuration, the translation part above the rotation part, each in
    the world frame about the end effector's position (body-frame sets rotated by R_WE)."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = canvas((5.5 * len(sets), 10))
    for col, (name, s) in enumerate(sets.items()):
        R = s["X"][:3, :3]
        for row, part in enumerate(("translation", "rotation")):
            p = s[(kind, part)]
            V = p["vertices"] @ R.T
            ax = fig.add_subplot(2, len(sets), row * len(sets) + col + 1, projection="3d")
            faces = Poly3DCollection(V[p["simplices"]], alpha=0.25,
                                     facecolor=_COLOURS[kind], edgecolor="none")  # fmt: skip
            ax.add_collection3d(faces)
            ax.scatter(V[:, 0], V[:, 1], V[:, 2], s=4, color="k")
            half = max(float(abs(V).max()), 1e-6)
            for i, c in enumerate(XYZ_COLORS):  # the end effector's axes, in the world
                ax.plot(*[[0.0, 0.6 * half * R[j, i]] for j in range(3)], color=c, lw=1.5)
            for setter in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
                setter(-half, half)
            ax.set_box_aspect((1, 1, 1))
            ax.set_xlabel("x")
            ax.set_ylabel("y")
            ax.set_zlabel("z")
            ax.set_title(f"{name}: {_TITLES[kind][row]}\nvolume {p['volume']:.3g}, "
                         f"nearest facet {p['nearest_facet']:.3g}", fontsize=9)  # fmt: skip
    number = figure_name.replace("fig_", "").replace("_", ".")
    fig.suptitle(f"Fig {number}: {'twist capacity' if kind == 'twist' else 'reachable set'} "
                 "at two configurations, in the world frame about the end effector")  # fmt: skip
    fig.savefig(path, dpi=100)


def plot_viable(path: Path, sets: dict) -> None:
    """Fig 5.22: the twist capacity × Δt and the reachable set from the plain joint sets
    (light) and from the viable ones (dark), translation parts, world frame."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = canvas((11, 5.5))
    R = sets["X"][:3, :3]
    for col, kind in enumerate(("twist", "reachable")):
        ax = fig.add_subplot(1, 2, col + 1, projection="3d")
        half = 1e-6
        for how, alpha in (("plain", 0.12), ("viable", 0.45)):
            p = sets[(kind, how)]
            V = p["vertices"] @ R.T
            faces = Poly3DCollection(V[p["simplices"]], alpha=alpha, facecolor=_COLOURS[kind],
                                     edgecolor="none")  # fmt: skip
            ax.add_collection3d(faces)
            ax.scatter(V[:, 0], V[:, 1], V[:, 2], s=3, color="k" if how == "viable" else "0.6")
            half = max(half, float(abs(V).max()))
        for setter in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
            setter(-half, half)
        ax.set_box_aspect((1, 1, 1))
        plain, viable = sets[(kind, "plain")], sets[(kind, "viable")]
        ax.set_title(f"{_TITLES[kind][0]}\nplain {plain['volume']:.3g}, viable (5.95) "
                     f"{viable['volume']:.3g}", fontsize=9)  # fmt: skip
    fig.suptitle("Fig 5.22: polytopes from the viable joint sets (dark) inside the plain "
                 "ones (light); near the limits, joint 4 moving to its bound")  # fmt: skip
    fig.savefig(path, dpi=100)
