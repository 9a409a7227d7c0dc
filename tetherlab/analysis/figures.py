"""Figures of the configuration analysis (the paper's Figs. 3-8) and of a plan, as PNG."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from ..model.formation import FormationAnalysis  # noqa: E402
from ..model.wrench import facet_polygons  # noqa: E402


def _sphere(ax, center, radius, color):
    u, v = np.mgrid[0 : 2 * np.pi : 24j, 0 : np.pi : 12j]
    ax.plot_surface(
        center[0] + radius * np.cos(u) * np.sin(v),
        center[1] + radius * np.sin(u) * np.sin(v),
        center[2] + radius * np.cos(v),
        color=color,
        alpha=0.45,
        linewidth=0,
    )


def draw_wrench_set_3d(ax, fa: FormationAnalysis, balls: list[tuple[np.ndarray, float]]):
    """The wrench set as a polytope with balls (centre, radius) inside, as in Figs. 4-6."""
    if fa.zonotope is not None and not fa.zonotope.degenerate_reason:
        polys = facet_polygons(fa.zonotope)
        ax.add_collection3d(
            Poly3DCollection(polys, facecolor="tab:blue", edgecolor="k", alpha=0.15, linewidth=0.5)
        )
        pts = np.concatenate(polys)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
    colors = plt.cm.autumn(np.linspace(0, 0.8, max(len(balls), 1)))
    for (c, r), col in zip(balls, colors, strict=False):
        if r > 0:
            _sphere(ax, c, r, col)
        ax.scatter(*c, color=col, s=8)
    ax.set_xlabel("$w_x$ (N)")
    ax.set_ylabel("$w_y$ (N)")
    ax.set_zlabel("$w_z$ (N)")


def draw_wrench_set_2d(ax, fa: FormationAnalysis, balls):
    if fa.zonotope is not None and not fa.zonotope.degenerate_reason:
        for seg in facet_polygons(fa.zonotope):
            ax.plot(seg[:, 0], seg[:, 1], "k-", lw=1)
    colors = plt.cm.autumn(np.linspace(0, 0.8, max(len(balls), 1)))
    for (c, r), col in zip(balls, colors, strict=False):
        if r > 0:
            ax.add_patch(plt.Circle(c, r, color=col, alpha=0.45))
        ax.plot(*c, "o", color=col, ms=3)
    ax.set_aspect("equal")
    ax.set_xlabel("$w_x$ (N)")
    ax.set_ylabel("$w_z$ (N)")
    ax.grid(alpha=0.3)


def space_box(ax, lo, hi, symbol: str, color: str, title: str):
    """An orthotope in three coordinates: the thrust space H (eq. 3) or the tension space
    T (eq. 4) of three UAVs."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array(
        [
            [lo[0], lo[1], lo[2]],
            [hi[0], lo[1], lo[2]],
            [hi[0], hi[1], lo[2]],
            [lo[0], hi[1], lo[2]],
            [lo[0], lo[1], hi[2]],
            [hi[0], lo[1], hi[2]],
            [hi[0], hi[1], hi[2]],
            [lo[0], hi[1], hi[2]],
        ]
    )
    faces = [[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [0, 3, 7, 4]]
    ax.add_collection3d(
        Poly3DCollection([corners[f] for f in faces], facecolor=color, edgecolor="k", alpha=0.15)
    )
    ax.set_xlim(0, hi.max())
    ax.set_ylim(0, hi.max())
    ax.set_zlim(0, hi.max())
    ax.set_xlabel(f"${symbol}_1$ (N)")
    ax.set_ylabel(f"${symbol}_2$ (N)")
    ax.set_zlabel(f"${symbol}_3$ (N)")
    ax.set_title(title)


def spaces_h_t(fig, cols: int, fa, thrust_min_n: float, thrust_max_n: float) -> None:
    """Subplots 1 and 2 of a `cols`-wide row: H and T of a three-tether formation."""
    n = fa.tension_max_n.shape[0]
    space_box(
        fig.add_subplot(1, cols, 1, projection="3d"),
        np.full(n, thrust_min_n),
        np.full(n, thrust_max_n),
        "f",
        "tab:orange",
        "thrust space H (eq. 3)",
    )
    space_box(
        fig.add_subplot(1, cols, 2, projection="3d"),
        fa.tension_min_n,
        fa.tension_max_n,
        "T",
        "tab:green",
        "tension space T (eq. 4)",
    )


def save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure(**kw):
    return plt.figure(**kw)
