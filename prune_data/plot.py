"""Pictures of labelled clouds and split rows: what a person would rather see than read.

Takes points with labels (1 removed, 0 kept, 255 not tree), a skeleton, or a row's points with
the tree each was given, and gives PNG figures (matplotlib, no display needed): front (x-z) and
side (y-z) views per cloud, and a side view along a row coloured by tree with the wrong wood
marked.

Usage::

    render_clouds([("before", points, labels)], "tree.png")
    render_split([("prune-data split", points, tree, wrong)], "row.png")
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prune_data.geometry import check_shape

COLOURS = {0: "#2f6fb3", 1: "#d62728", 255: "#b0b0b0"}
NAMES = {0: "kept", 1: "removed", 255: "not tree"}


def render_clouds(panels: list[tuple[str, np.ndarray, np.ndarray]], path: str | Path, *, max_points: int = 60000,
                  seed: int = 0, title: str | None = None) -> None:
    """Draw each (title, (N, 3) points, (N,) labels) panel as front and side views into one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from prune_data.io import atomic_path

    rng = np.random.default_rng(seed)
    fig, axes = plt.subplots(2, len(panels), figsize=(3.2 * len(panels), 8.5), squeeze=False)
    for col, (name, pts, labels) in enumerate(panels):
        check_shape(pts, (None, 3), f"{name} points")
        check_shape(labels, (len(pts),), f"{name} labels")
        keep = rng.permutation(len(pts))[:max_points]
        pts, labels = pts[keep], labels[keep]
        order = np.argsort(labels == 1)  # removed points on top
        pts, labels = pts[order], labels[order]
        c = pts.mean(axis=0)
        for row, (ax_i, lab) in enumerate(((0, "x (m)"), (1, "y (m)"))):
            ax = axes[row, col]
            for value in (255, 0, 1):
                m = labels == value
                ax.scatter(pts[m, ax_i] - c[ax_i], pts[m, 2] - pts[:, 2].min(), s=0.3 if value != 1 else 0.8,
                           c=COLOURS[value], label=NAMES[value], linewidths=0, rasterized=True)
            ax.set_aspect("equal")
            ax.set_xlabel(lab)
            ax.set_ylabel("z (m)")
            ax.set_title(f"{name} ({'front' if row == 0 else 'side'})", fontsize=9)
    handles = [plt.Line2D([], [], marker="o", ls="", color=COLOURS[v], label=NAMES[v]) for v in (0, 1, 255)]
    fig.legend(handles=handles, loc="lower center", ncol=3, frameon=False)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.03, 1, 0.97 if title else 1))
    path = Path(path)
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def render_reconstruction(points: np.ndarray, skeleton, path: str | Path, *, found: np.ndarray | None = None,
                          truth: np.ndarray | None = None, title: str | None = None, max_points: int = 40000, seed: int = 0) -> None:
    """Front (x-z) and side (y-z) views: points in grey, skeleton edges by radius, found cuts
    as red crosses and true cuts as green circles (both (K, 3), optional)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from prune_data.io import atomic_path

    rng = np.random.default_rng(seed)
    pts = points[rng.permutation(len(points))[:max_points]]
    v = np.flatnonzero(skeleton.parent >= 0)
    fig, axes = plt.subplots(1, 2, figsize=(9, 7))
    for ax, (i, name) in zip(axes, ((0, "x (m)"), (1, "y (m)")), strict=True):
        ax.scatter(pts[:, i], pts[:, 2], s=0.2, c="#c0c0c0", linewidths=0, rasterized=True)
        segs = np.stack([skeleton.xyz_m[skeleton.parent[v]][:, [i, 2]], skeleton.xyz_m[v][:, [i, 2]]], axis=1)
        lc = LineCollection(segs, linewidths=0.5 + 150 * skeleton.radius_m[v], colors="#5b3a1e")
        ax.add_collection(lc)
        if truth is not None and len(truth):
            ax.scatter(truth[:, i], truth[:, 2], s=60, facecolors="none", edgecolors="#2ca02c", linewidths=1.5, label="true cut")
        if found is not None and len(found):
            ax.scatter(found[:, i], found[:, 2], s=40, marker="x", c="#d62728", linewidths=1.5, label="detected cut")
        ax.set_aspect("equal")
        ax.set_xlabel(name)
        ax.set_ylabel("z (m)")
    axes[0].legend(loc="upper right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(Path(path), overwrite=True) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def render_split(panels: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]], path: str | Path, *,
                 max_points: int = 150000, seed: int = 0, title: str | None = None) -> None:
    """A row split into trees, one panel per (title, (N, 3) points in metres, (N,) tree number (0 for
    none), (N,) True where the point's tree is wrong): a side view along the row (x-z) coloured by
    tree, points in no tree in grey, wrong ones in black on top."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from prune_data.io import atomic_path

    rng = np.random.default_rng(seed)
    palette = plt.get_cmap("tab10").colors
    fig, axes = plt.subplots(len(panels), 1, figsize=(13, 2.9 * len(panels)), squeeze=False)
    for ax, (name, pts, tree, wrong) in zip(axes[:, 0], panels, strict=True):
        check_shape(pts, (None, 3), f"{name} points")
        check_shape(tree, (len(pts),), f"{name} trees")
        check_shape(wrong, (len(pts),), f"{name} wrong")
        keep = rng.permutation(len(pts))[:max_points]
        pts, tree, wrong = pts[keep], tree[keep], wrong[keep]
        x0, z0 = pts[:, 0].min(), pts[:, 2].min()
        none = tree == 0
        ax.scatter(pts[none, 0] - x0, pts[none, 2] - z0, s=0.2, c="#c8c8c8", linewidths=0, rasterized=True)
        right = ~none & ~wrong
        ax.scatter(pts[right, 0] - x0, pts[right, 2] - z0, s=0.3, linewidths=0, rasterized=True,
                   c=[palette[int(t) % len(palette)] for t in tree[right]])
        ax.scatter(pts[wrong, 0] - x0, pts[wrong, 2] - z0, s=0.8, c="black", linewidths=0, rasterized=True)
        ax.set_aspect("equal")
        ax.set_xlabel("along the row (m)")
        ax.set_ylabel("z (m)")
        ax.set_title(name, fontsize=9)
    handles = [plt.Line2D([], [], marker="o", ls="", color="black", label="wood given to the wrong tree (or none)"),
               plt.Line2D([], [], marker="o", ls="", color="#c8c8c8", label="in no tree (ground, wires, posts)")]
    fig.legend(handles=handles, loc="lower center", ncol=2, frameon=False)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.04, 1, 0.96 if title else 1))
    with atomic_path(Path(path), overwrite=True) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
