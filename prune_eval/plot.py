"""Pictures of the robot model and of generated poses (matplotlib, no display needed).

Takes the sphere model, a world and a cut; gives PNG files: the robot's spheres over its frames
at a few configurations, and the approach and cut poses on the circle around a cut, green where
the pruner is free and red where it collides (as the paper's Figure 1c).

Usage::

    python -m prune_eval.plot --data ../shared/data --out docs/img
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from prune_eval.robot import FRAME_NAMES, Q_READY_RAD, load_robot
from prune_eval.spheres import load_spheres


def _sphere_mesh(c: np.ndarray, r: float, n: int = 10):
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, n // 2 + 1))
    return (c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v), c[2] + r * np.cos(v))


def _equal_axes(ax, pts: np.ndarray) -> None:
    lo, hi = pts.min(0), pts.max(0)
    mid, half = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)


def render_spheres(path: Path, configurations: list[np.ndarray] | None = None) -> Path:
    """The robot's collision spheres, coloured by link, at the given configurations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robot, model = load_robot(), load_spheres()
    qs = configurations or [Q_READY_RAD, np.array([0.6, 0.3, -0.4, -1.6, 0.5, 2.2, -0.6])]
    fig = plt.figure(figsize=(5.5 * len(qs), 5.5))
    cmap = plt.get_cmap("tab10")
    for i, q in enumerate(qs):
        ax = fig.add_subplot(1, len(qs), i + 1, projection="3d")
        frames = robot.fk(q)[0]
        centers = model.world(frames)
        for c, r, f in zip(centers, model.radius_m, model.frame):
            ax.plot_surface(*_sphere_mesh(c, r), color=cmap(f % 10), alpha=0.35, linewidth=0)
        chain = frames[:, :3, 3]
        ax.plot(*chain.T, "k.-", lw=2)
        _equal_axes(ax, np.vstack([centers + model.radius_m.max(), centers - model.radius_m.max()]))
        ax.set_title(f"{len(model.radius_m)} spheres, q = [{', '.join(f'{v:.1f}' for v in q)}]", fontsize=8)
        ax.view_init(elev=18, azim=-60 + 40 * i)
    handles = [plt.Line2D([], [], color=cmap(f % 10), lw=6, alpha=0.5, label=FRAME_NAMES[f])
               for f in np.unique(model.frame)]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=7)
    fig.suptitle("Panda with pruner as spheres (each sticks out of its mesh by at most the stated bound)")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def render_pose_candidates(path: Path, world, t_c: np.ndarray, v_c: np.ndarray, radius_m: float,
                           T_world_base: np.ndarray, *, r_approach_m: float = 0.15, r_cut_m: float = 0.01,
                           n_theta: int = 24, view_m: float = 0.35) -> Path:
    """Approach and cut poses on the circle around a cut: green free, red colliding (pruner alone)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from prune_eval.collision import CollisionChecker
    from prune_eval.poses import pose_generating

    thetas = np.linspace(-np.pi, np.pi, n_theta, endpoint=False)
    approach = pose_generating(t_c, v_c, r_approach_m, thetas)
    cut = pose_generating(t_c, v_c, r_cut_m, thetas)
    free_a = CollisionChecker(world, T_world_base).tool_free(approach)
    # at the cut pose the target branch is in the jaw by design: leave it out
    target = world.near(t_c, radius_m + 0.03)
    free_c = CollisionChecker(world.without(target), T_world_base).tool_free(cut)
    fig = plt.figure(figsize=(11, 5.5))
    for i, (elev, azim) in enumerate([(20, -70), (70, -90)]):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        for cap in world.capsules:
            p0, p1 = cap[:3], cap[3:6]
            if min(np.linalg.norm(p0 - t_c), np.linalg.norm(p1 - t_c)) < view_m * 1.5:
                ax.plot(*np.c_[p0, p1], color="saddlebrown", lw=max(cap[6], cap[7]) * 250, alpha=0.6,
                        solid_capstyle="round")
        n = np.asarray(v_c) / np.linalg.norm(v_c)
        ax.quiver(*t_c, *(0.08 * n), color="k", lw=2)
        for T, free, size in ((approach, free_a, 0.035), (cut, free_c, 0.02)):
            for Ti, ok in zip(T, free):
                col = "limegreen" if ok else "red"
                ax.quiver(*Ti[:3, 3], *(size * Ti[:3, 2]), color=col, lw=1.2)
                ax.scatter(*Ti[:3, 3], color=col, s=8)
        pts = np.vstack([approach[:, :3, 3], t_c[None] + view_m, t_c[None] - view_m])
        _equal_axes(ax, pts)
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(f"approach r_a={r_approach_m} m: {free_a.sum()}/{n_theta} free; "
                     f"cut r_c={r_cut_m} m: {free_c.sum()}/{n_theta} free", fontsize=8)
    fig.suptitle("Pose generating around a cut (arrows: TCP approach axis; black: cut normal)")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description="Draw the robot's spheres and generated poses around a real cut.")
    ap.add_argument("--data", type=Path, required=True, help="shared data folder with qsm_models/")
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    ap.add_argument("--model", default="Apple_11_10_13")
    args = ap.parse_args()

    from prune_data.dataset_io import read_cylinders
    from prune_eval.collision import World
    from prune_eval.poses import base_poses

    args.out.mkdir(parents=True, exist_ok=True)
    render_spheres(args.out / "robot_spheres.png")
    start, axis, radius, _ = read_cylinders(args.data / "qsm_models" / f"{args.model}.txt")
    world = World.from_cylinders(start, axis, radius)
    lo, hi = world.aabb_m
    T_world_base = base_poses(lo, hi)[1]
    # the models carry no pruning labels: cut a side branch (1-2.5 cm thick) a third of the way
    # along a cylinder, the one nearest a point half a metre in front of the robot's shoulder
    front = T_world_base[:3, 3] + [0, 0, 0.333] + 0.5 * T_world_base[:3, 0]
    side = np.flatnonzero((radius >= 0.01) & (radius <= 0.025))
    k = side[np.argmin(np.linalg.norm(start[side] + axis[side] / 3 - front, axis=1))]
    render_pose_candidates(args.out / "pose_candidates.png", world, start[k] + axis[k] / 3, axis[k], radius[k],
                           T_world_base)
    print(f"wrote {args.out / 'robot_spheres.png'} and {args.out / 'pose_candidates.png'}")


if __name__ == "__main__":
    main()
