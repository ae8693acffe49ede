"""Pictures of the robot model and of generated poses (matplotlib, no display needed).

Takes the sphere model, a world and a cut, an execution, IK solutions; gives PNG files: the
robot's spheres over its frames at a few configurations; the approach and cut poses on the circle
around a cut, green where the pruner is free and red where it collides (as the paper's Figure 1c);
an execution's joint positions and velocities against their limits; and many IK solutions of one
pose with the arms overlaid.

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


def render_pose_candidates(path: Path, world, t_c: np.ndarray, v_c: np.ndarray, T_world_base: np.ndarray, *,
                           r_approach_m: float = 0.15, r_cut_m: float = 0.01, n_theta: int = 24, view_m: float = 0.35) -> Path:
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
    target = world.cut_branch(t_c)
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


def render_execution(path: Path, result, *, title: str = "") -> Path:
    """Joint positions and velocities of an execution against their limits; the approach shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robot = load_robot()
    fig, axes = plt.subplots(2, 7, figsize=(18, 5), sharex=True)
    t0 = result.t_s[result.approach_start] if result.approach_start < len(result.t_s) else None
    for j in range(7):
        for row, (values, lo, hi, unit) in enumerate([
                (result.q_rad[:, j], robot.q_lower_rad[j], robot.q_upper_rad[j], "rad"),
                (result.qd_rad_s[:, j], -robot.qd_max_rad_s[j], robot.qd_max_rad_s[j], "rad/s")]):
            ax = axes[row, j]
            ax.plot(result.t_s, values, color="C0", lw=1.2)
            ax.axhline(lo, color="r", ls="--", lw=0.8)
            ax.axhline(hi, color="r", ls="--", lw=0.8)
            if t0 is not None:
                ax.axvspan(t0, result.t_s[-1], color="C2", alpha=0.12)
            ax.set_title(f"joint {j + 1} ({unit})", fontsize=8)
            ax.tick_params(labelsize=7)
        axes[1, j].set_xlabel("t (s)", fontsize=8)
    fig.suptitle(title or f"moving stage (white) then PBS approach (green): {result.status.value}")
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path


def render_ik_solutions(path: Path, q_rad: np.ndarray, T_base_tcp: np.ndarray, *, max_arms: int = 60) -> Path:
    """Many IK solutions of one pose, the arms overlaid (link origins joined), coloured by q7."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robot = load_robot()
    pick = np.linspace(0, len(q_rad) - 1, min(max_arms, len(q_rad))).astype(int)
    q = q_rad[pick]
    frames = robot.fk(q)
    cmap = plt.get_cmap("viridis")
    colors = cmap((q[:, 6] - robot.q_lower_rad[6]) / (robot.q_upper_rad[6] - robot.q_lower_rad[6]))
    fig = plt.figure(figsize=(11, 5.5))
    for i, (elev, azim) in enumerate([(20, -60), (20, 30)]):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        for f, c in zip(frames, colors):
            chain = f[:, :3, 3]
            ax.plot(*chain.T, color=c, lw=1.0, alpha=0.7)
        ax.scatter(*T_base_tcp[:3, 3], color="r", s=40)
        ax.quiver(*T_base_tcp[:3, 3], *(0.1 * T_base_tcp[:3, 2]), color="r")
        _equal_axes(ax, frames[:, :, :3, 3].reshape(-1, 3))
        ax.view_init(elev=elev, azim=azim)
    fig.suptitle(f"{len(q_rad)} refined IKFlow solutions of one TCP pose (red); {len(q)} drawn, colour = q7")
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
    from prune_eval.poses import BasePoseConfig, base_poses

    args.out.mkdir(parents=True, exist_ok=True)
    render_spheres(args.out / "robot_spheres.png")
    start, axis, radius, _ = read_cylinders(args.data / "qsm_models" / f"{args.model}.txt")
    world = World.from_cylinders(start, axis, radius)
    lo, hi = world.aabb_m
    T_world_base = base_poses(lo, hi, BasePoseConfig(standoff_m=0.35))[1]  # where docs/robot.md's pictures stand
    # the models carry no pruning labels: cut a side branch (1-2.5 cm thick) a third of the way
    # along a cylinder, the one nearest a point half a metre in front of the robot's shoulder
    front = T_world_base[:3, 3] + [0, 0, 0.333] + 0.5 * T_world_base[:3, 0]
    side = np.flatnonzero((radius >= 0.01) & (radius <= 0.025))
    k = side[np.argmin(np.linalg.norm(start[side] + axis[side] / 3 - front, axis=1))]
    render_pose_candidates(args.out / "pose_candidates.png", world, start[k] + axis[k] / 3, axis[k], T_world_base)
    render_execution(args.out / "execution.png", example_execution())
    from prune_eval.ik.flow import load_flow
    from prune_eval.ik.solvers import FlowSolver

    robot = load_robot()
    q_true = np.array([0.4, 0.3, -0.3, -1.9, 0.2, 2.0, 0.5])
    T = robot.tcp_pose(q_true)[0]
    res = FlowSolver(load_flow()).solve(T, 1000, seed=0)
    render_ik_solutions(args.out / "ik_solutions.png", res.q_rad, T)
    print(f"wrote robot_spheres, pose_candidates, execution and ik_solutions (.png) to {args.out}")


def example_execution():
    """Plan and execute one cut on a small tree (the one of the servo test): the execution result."""
    from prune_eval.collision import CollisionChecker, World
    from prune_eval.ik.solvers import free_ik_farthest_from_limits
    from prune_eval.plan.rrtc import RRTCConfig, plan_rrtc
    from prune_eval.plan.smooth import time_parameterize
    from prune_eval.poses import BasePoseConfig, base_poses, facing_theta, pose_generating
    from prune_eval.robot import QDD_MAX_RAD_S2
    from prune_eval.scene import Scene
    from prune_eval.servo import execute

    caps = np.array([[0, 0, 0, 0, 0, 0.8, 0.05, 0.04], [0, 0, 0.8, 0, 0, 1.6, 0.04, 0.02],
                     [0, 0, 0.8, 0, -0.4, 0.9, 0.015, 0.008], [0, 0, 1.1, 0.4, 0, 1.3, 0.015, 0.008]])
    cut, normal = np.array([0.0, -0.2, 0.85]), np.array([0.0, -0.4, 0.1]) / np.linalg.norm([0.0, -0.4, 0.1])
    world = World(caps)
    lo, hi = world.aabb_m
    T_world_base = base_poses(lo, hi, BasePoseConfig(shoulder_fractions=(0.5,), standoff_m=0.35))[0]
    theta = facing_theta(cut, normal, T_world_base[:3, 3])
    T_a = pose_generating(cut, normal, 0.12, [theta])[0]
    T_c = pose_generating(cut, normal, 0.01, [theta])[0]
    checker = CollisionChecker(world, T_world_base)
    q_a = free_ik_farthest_from_limits(checker, T_a)
    robot = load_robot()
    plan = plan_rrtc(checker, Q_READY_RAD, q_a[None], config=RRTCConfig(seed=0))
    traj = time_parameterize(plan.path_rad, robot.qd_max_rad_s, QDD_MAX_RAD_S2, speed_fraction=0.5)
    target = set(np.flatnonzero(world.cut_branch(cut)).tolist())
    with Scene(world, T_world_base) as scene:
        return execute(scene, traj, T_c, cut, target_capsules=target)


if __name__ == "__main__":
    main()
