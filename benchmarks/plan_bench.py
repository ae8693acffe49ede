"""Planning benchmark: our vectorized RRT-Connect against OMPL's on the same problems and checker, and PBS.

Problems: the robot at each of the 8 base poses in front of real orchard tree models
(``qsm_models/``: cuts on side branches, 1-5 cm thick, a third of the way along a cylinder, as the
models carry no pruning labels) and of synthetic orchard trees (``--orchard``: their true cuts).
Per (tree, base) up to ``--per-base`` cuts within reach; for each, the approach pose facing the
base (r_a = 0.12 m) and a collision-free IK solution of it as the goal: of the solutions by
damped least squares from 64 seeded random starts, the free one farthest from the joint limits
(the same problems on every run, which TRAC-IK's racing solvers do not give); the start is the
ready pose. Both planners get the same goal, checker (32 states per radian) and range, and a
30 s limit (5 s with ``--quick``). OMPL runs twice: as shipped (the paper's baseline, and the
``speedup_median``), and with our straight-motion check first (``*_direct_first``), so that only
the search differs. Times: each problem that every planner solved is planned ``--repeats``
times, interleaved, and each planner's time is that problem's median. The first round alone
(cold caches: the checker's grid was just built and IK ran in between; ours always first)
is reported too, as ``median_ms_*_first_round``; solve rates count the first round's single try.
PBS: every solved plan of ours is time-parameterized at half speed and executed in PyBullet, then
servoed to the cut pose (r_c = 0.01 m).

Like for like: OMPL's validity check is a Python callback per state ("OMPL through a Python
callback"), and ours tries the straight motion first, which solves most problems without a search.
The headline, ``speedup_searched_paired``, is therefore the median over the problems that needed a
search (ours did not solve them by the straight motion), paired per problem, of OMPL's time with the
same straight-motion check first over ours. ``speedup_median`` (OMPL as shipped, medians over each
planner's solved problems) is kept for continuity under its own name.

VAMP (``--vamp``, when the ``vamp`` module imports; nothing is installed): the paper's own
vectorized planner on the same starts, goals and trees, in its base frame, with its own Panda (the
Franka hand, not our pruner, so a goal may be invalid for it: counted apart), capsules of the
larger end radius (VAMP has no round cones) and a ground cuboid 3 cm below the ground (VAMP checks
its base link against every obstacle). Its times are its own clock (``PlanningResult.nanoseconds``,
the C++ solve) and the wall time of the Python call; ``*_searched_vamp*`` pairs it with ours on the
problems both searched (neither solved it by the straight motion) and solved. VAMP's sampler takes
no seed: each problem gets its own stretch of its random stream (``VAMP_STREAM_STRIDE`` samples
apart), as ours gets its own seed, so that a median over problems is a median over searches (one
stream for every problem would time one search of each, the same draws every time). Beside ours as the evaluator runs it, ours with VAMP's
search (``planner.search=vamp``: dynamic domain, balancing, VAMP's connect step;
``*_vamp_search``) and, where robot geometry would otherwise decide, ours with VAMP's own Panda
spheres and VAMP's search (``vamp_sphere_model``; ``*_vamp_spheres``).
Two clocks for ours beside VAMP: ``*_vamp_paired`` and ``ratio_*`` time our Python call
(``PlanResult.planning_time_s``: the call's conversions, then the compiled search), against VAMP's own
clock; ``*_own_clock`` time ours by its own clock too (``PlanResult.search_time_s``, read inside the
compiled call: the ends' checks, the search and the raw path), the span VAMP's clock covers, so that
only those compare like for like.
``us_per_config_*``: microseconds per state of free motions at the first base pose of each tree
(``per_state_us``), ours and VAMP's, by tree size in ``us_per_config_by_tree``.

VAMP's sphere cage (``--cage N``, with ``--vamp``): VAMP's own benchmark problem
(``scripts/sphere_cage_example.py`` of its repository: 14 spheres of 0.2 m around the base, each
jittered by up to 1 cm per trial, a fixed start and goal), N trials, with a ground at z = 0 (for
VAMP 3 cm lower). Ours plans four ways (``CAGE_VARIANTS``: with the pruner or with VAMP's Panda
spheres, our search or VAMP's), VAMP with its Panda and hand; a trial whose ends are invalid for
a robot is counted apart. Each trial is planned ``--repeats`` times by each, interleaved;
``median_ms_cage_*`` are medians over the trials of each one's median, paired with VAMP
(``ratio_cage_vamp_over_*``; ``*_own_clock`` on both planners' own clocks), with the median
iterations beside.

Usage::

    python benchmarks/plan_bench.py [--quick] --data ../shared/data [--orchard /tmp/orchard21] [--vamp] [--cage 100]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import statistics
import sys
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._common import machine  # noqa: E402

REACH_M = 0.85
"""Cuts within this distance of the shoulder make problems: nearer than the evaluator's reach gate
(``prune_eval.methods.REACH_M``, 0.995 m), so that the approach pose, 12 cm farther out, is within
reach too."""
VAMP_GROUND_DROP_M = 0.03


def vamp_environment(caps: np.ndarray, T_world_base: np.ndarray, ground_z_m: float):
    """The world's capsules in the base frame as VAMP capsules (the larger end radius) and a ground cuboid."""
    import vamp
    from scipy.spatial.transform import Rotation

    T_base_world = np.linalg.inv(T_world_base)
    env = vamp.Environment()
    for cap in caps:
        p0 = T_base_world[:3, :3] @ cap[:3] + T_base_world[:3, 3]
        p1 = T_base_world[:3, :3] @ cap[3:6] + T_base_world[:3, 3]
        axis = p1 - p0
        length = float(np.linalg.norm(axis))
        radius = float(max(cap[6], cap[7]))
        if length < 1e-9:
            env.add_sphere(vamp.Sphere(p0.tolist(), radius))
            continue
        # VAMP's capsule lies along its local z; Euler angles in its static x-y-z convention
        rot, _ = Rotation.align_vectors([axis / length], [[0.0, 0.0, 1.0]])
        env.add_capsule(vamp.Cylinder(((p0 + p1) / 2).tolist(), rot.as_euler("xyz").tolist(), radius, length))
    ground_z = ground_z_m - T_world_base[2, 3] - VAMP_GROUND_DROP_M
    env.add_cuboid(vamp.Cuboid([0.0, 0.0, ground_z - 0.05], [0.0, 0.0, 0.0], [5.0, 5.0, 0.05]))
    return env


VAMP_STREAM_STRIDE = 100_000
"""Samples between the starts of two problems' VAMP random streams (a search here draws at most a few
thousand): each problem gets its own stream, as ours gets its own seed; a problem's repeats reuse it."""


def vamp_rng(stream: int):
    """VAMP's xorshift sampler, ``stream * VAMP_STREAM_STRIDE`` samples on (VAMP's sampler takes no seed)."""
    import vamp

    rng = vamp.panda.xorshift()
    rng.skip(stream * VAMP_STREAM_STRIDE)
    return rng


def plan_vamp(env, start: np.ndarray, goal: np.ndarray, stream: int) -> dict:
    """One VAMP RRT-Connect plan (VAMP's default search: dynamic domain, balancing, range 1.0 for
    the Panda) on random stream ``stream``: solved, iterations, its own clock and the Python
    call's wall time (s)."""
    import time

    import vamp

    settings = vamp.RRTCSettings()
    settings.range = vamp.ROBOT_RRT_RANGES["panda"]
    rng = vamp_rng(stream)
    s, g = np.asarray(start, np.float32), np.asarray(goal, np.float32)
    t0 = time.perf_counter()
    res = vamp.panda.rrtc(s, g, env, settings, rng)
    wall = time.perf_counter() - t0
    return {"solved": bool(res.solved), "s": res.nanoseconds * 1e-9, "wall_s": wall, "iterations": int(res.iterations)}


def search_settings(mode: str) -> dict:
    """``RRTCConfig`` settings of our planner searching as ``planner.search=mode`` does."""
    from prune_eval.methods.planner import SEARCH_SETTINGS, SearchMode

    return SEARCH_SETTINGS[SearchMode(mode)]


def vamp_sphere_model(robot):
    """VAMP's Panda (arm and Franka hand, 59 spheres) as a ``SphereModel`` for our checker.

    Each sphere is fixed to the frame of ours in which it does not move over random
    configurations (VAMP's kinematics are the same Panda's); spheres fixed to the flange beyond
    it (the hand) go to the pruner's frame, so that our self-collision pairs apply to them as to
    the pruner. Our self-collision pairs are kept.
    """
    import vamp

    from prune_eval.robot import FRAME_NAMES
    from prune_eval.spheres import SphereModel, load_spheres

    qs = np.random.default_rng(0).uniform(robot.q_lower_rad, robot.q_upper_rad, (4, robot.dof))
    p = np.array([[[sp.x, sp.y, sp.z] for sp in vamp.panda.fk(q.astype(np.float32))] for q in qs])  # (4, S, 3)
    radius = np.array([sp.r for sp in vamp.panda.fk(qs[0].astype(np.float32))])
    T = np.array([robot.fk(q)[0] for q in qs])  # (4, F, 4, 4)
    local = np.einsum("cfji,cfsj->cfsi", T[:, :, :3, :3], p[:, None] - T[:, :, None, :3, 3])  # (4, F, S, 3)
    spread = local.std(axis=0).max(axis=-1)  # (F, S): how far a sphere moves in each frame
    if spread.min(axis=0).max() > 1e-5:
        raise SystemExit("VAMP's Panda spheres are not fixed to any frame of ours: the kinematics differ")
    # the first frame that holds it still: a sphere on a joint's axis stays on the parent link (the
    # base's spheres on joint 1's axis then stay off the ground check, as VAMP's base link is)
    frame = spread.argmin(axis=0)
    link7, link8, pruner = (FRAME_NAMES.index(n) for n in ("panda_link7", "panda_link8", "pruner"))
    on_flange = spread[link7] < 1e-5
    beyond = local.mean(axis=0)[link8][:, 2] >= 0
    frame[on_flange] = np.where(beyond[on_flange], pruner, link7)
    centre = local.mean(axis=0)[frame, np.arange(len(frame))]
    return SphereModel(center_link_m=centre, radius_m=radius, frame=frame.astype(np.int64),
                       self_pairs=load_spheres().self_pairs, margin_m={})


CAGE_START = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
CAGE_GOAL = np.array([2.35, 1.0, 0.0, -0.8, 0.0, 2.5, 0.785])
CAGE_CENTRES = np.array([[0.55, 0, 0.25], [0.35, 0.35, 0.25], [0, 0.55, 0.25], [-0.55, 0, 0.25], [-0.35, -0.35, 0.25],
                         [0, -0.55, 0.25], [0.35, -0.35, 0.25], [0.35, 0.35, 0.8], [0, 0.55, 0.8], [-0.35, 0.35, 0.8],
                         [-0.55, 0, 0.8], [-0.35, -0.35, 0.8], [0, -0.55, 0.8], [0.35, -0.35, 0.8]])
CAGE_RADIUS_M, CAGE_JITTER_M = 0.2, 0.01


def cage_trials(n: int, seed: int = 0) -> list[np.ndarray]:
    """``n`` jittered copies of VAMP's sphere cage: (14, 3) centres each (m, in the base frame)."""
    rng = np.random.default_rng(seed)
    return [CAGE_CENTRES + rng.uniform(-CAGE_JITTER_M, CAGE_JITTER_M, CAGE_CENTRES.shape) for _ in range(n)]


CAGE_VARIANTS = {"ours": ("connect", False), "ours_vamp_search": ("vamp", False),
                 "ours_vamp_spheres": ("connect", True), "ours_vamp_spheres_vamp_search": ("vamp", True)}
"""Our planner on the cage: (``planner.search``, with VAMP's Panda spheres instead of the pruner's robot)."""


def cage_bench(n: int, repeats: int, timeout_s: float, console) -> dict:
    """Ours (four ways, ``CAGE_VARIANTS``) and VAMP on ``n`` sphere-cage trials (module docstring)."""
    import vamp

    from prune_eval.collision import CollisionChecker, World
    from prune_eval.plan.rrtc import RRTCConfig, plan_rrtc
    from prune_eval.robot import load_robot

    vamp_spheres = vamp_sphere_model(load_robot())
    searches = {name: search_settings(mode) for name, (mode, _) in CAGE_VARIANTS.items()}
    rows = []
    for k, centres in enumerate(cage_trials(n)):
        caps = np.column_stack([centres, centres, np.full(len(centres), CAGE_RADIUS_M), np.full(len(centres), CAGE_RADIUS_M)])
        checkers = {False: CollisionChecker(World(caps, ground_z_m=0.0), np.eye(4)),
                    True: CollisionChecker(World(caps, ground_z_m=0.0), np.eye(4), spheres=vamp_spheres)}
        env = vamp.Environment()
        for c in centres:
            env.add_sphere(vamp.Sphere(c.tolist(), CAGE_RADIUS_M))
        env.add_cuboid(vamp.Cuboid([0.0, 0.0, -VAMP_GROUND_DROP_M - 0.05], [0.0, 0.0, 0.0], [5.0, 5.0, 0.05]))
        ends = np.vstack([CAGE_START, CAGE_GOAL])
        ok = {name: bool(checkers[sph].valid(ends).all()) for name, (_, sph) in CAGE_VARIANTS.items()}
        ok["vamp"] = bool(vamp.panda.validate(CAGE_START.astype(np.float32), env)) and bool(
            vamp.panda.validate(CAGE_GOAL.astype(np.float32), env))
        row = {"ok": ok, "s": {m: [] for m in ok}, "own_s": {m: [] for m in CAGE_VARIANTS}, "vamp_wall_s": [],
               "solved": dict.fromkeys(ok, False),
               "iterations": dict.fromkeys(ok, 0)}
        for _ in range(repeats):
            for name, (_, sph) in CAGE_VARIANTS.items():
                if ok[name]:
                    res = plan_rrtc(checkers[sph], CAGE_START, CAGE_GOAL[None],
                                    config=RRTCConfig(timeout_s=timeout_s, seed=k, **searches[name]))
                    row["solved"][name], row["iterations"][name] = res.solved, res.iterations
                    row["s"][name].append(res.planning_time_s)
                    row["own_s"][name].append(res.search_time_s)
            if ok["vamp"]:
                vp = plan_vamp(env, CAGE_START, CAGE_GOAL, stream=k)
                row["solved"]["vamp"], row["iterations"]["vamp"] = vp["solved"], vp["iterations"]
                row["s"]["vamp"].append(vp["s"])
                row["vamp_wall_s"].append(vp["wall_s"])
        rows.append(row)
    out = {"problems_cage": len(rows), "cage_vamp_streams": f"one per trial, {VAMP_STREAM_STRIDE} samples apart"}
    for name in [*CAGE_VARIANTS, "vamp"]:
        valid = [r for r in rows if r["ok"][name]]
        out[f"cage_ends_invalid_{name}"] = len(rows) - len(valid)
        out[f"solve_rate_cage_{name}"] = round(float(np.mean([r["solved"][name] for r in valid])), 3) if valid else None
    for name in CAGE_VARIANTS:
        both = [r for r in rows if r["solved"][name] and r["solved"]["vamp"]]
        ours = [statistics.median(r["s"][name]) for r in both]
        vam = [statistics.median(r["s"]["vamp"]) for r in both]
        out[f"problems_cage_paired_{name}"] = len(both)
        out[f"median_ms_cage_{name}"] = round(statistics.median(ours) * 1e3, 3) if both else None
        out[f"median_iterations_cage_{name}"] = int(statistics.median([r["iterations"][name] for r in both])) if both else None
        out[f"ratio_cage_vamp_over_{name}"] = round(statistics.median(np.divide(vam, ours)), 3) if both else None
        # like for like: both planners' own clocks (ours from inside its compiled call, as VAMP's)
        own = [statistics.median(r["own_s"][name]) for r in both]
        out[f"median_ms_cage_{name}_own_clock"] = round(statistics.median(own) * 1e3, 3) if both else None
        out[f"ratio_cage_vamp_over_{name}_own_clock"] = round(statistics.median(np.divide(vam, own)), 3) if both else None
    # VAMP's own medians over every trial it solved (the paired ones are in ratio_cage_vamp_over_*)
    solved = [r for r in rows if r["solved"]["vamp"]]

    def ms_median(values):
        return round(statistics.median(values) * 1e3, 3) if values else None

    out["median_ms_cage_vamp"] = ms_median([statistics.median(r["s"]["vamp"]) for r in solved])
    out["median_ms_cage_vamp_python_call"] = ms_median([statistics.median(r["vamp_wall_s"]) for r in solved])
    out["median_iterations_cage_vamp"] = int(statistics.median([r["iterations"]["vamp"] for r in solved])) if solved else None
    console.print(f"sphere cage: {len(rows)} trials")
    return out


def per_state_us(checkers: dict, venv, robot, rng, motions: int = 12, repeats: int = 9) -> dict:
    """Microseconds per state of a collision-free motion: ours (each checker, by name) and VAMP's.

    Motions of 1-3 rad between random configurations that every checker and VAMP find free, so
    that no check exits early; each time is divided by the motion's states (both check eight at a
    time, the last batch padded). Ours: the compiled motion check called from Python, less the
    same call on no motion (the call's overhead). VAMP: its own clock on an RRT-Connect query whose
    straight motion is free (``PlanningResult.nanoseconds`` then covers that one motion check, at
    its planning resolution; its Python ``validate_motion`` checks at a resolution of 1 and
    converts the environment on every call). Each motion is timed ``repeats`` times (the median);
    gives the median over the motions.
    """
    import time

    import vamp

    def timed(fn, *args) -> float:
        out = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn(*args)
            out.append(time.perf_counter() - t0)
        return statistics.median(out)

    settings = vamp.RRTCSettings()
    per = {name: [] for name in [*checkers, "vamp"]}
    for _ in range(4000):
        if len(per["vamp"]) >= motions:
            break
        a, b = robot.sample(2, rng)
        d = float(np.linalg.norm(b - a))
        if not 1.0 <= d <= 3.0:
            continue
        a32, b32 = a.astype(np.float32), b.astype(np.float32)
        if not all(c.valid(np.vstack([a, b])).all() and c.valid_motion(a, b) for c in checkers.values()):
            continue
        runs = [vamp.panda.rrtc(a32, b32, venv, settings, vamp.panda.xorshift()) for _ in range(repeats)]
        if not all(r.solved and r.iterations == 0 for r in runs):  # VAMP found the straight motion blocked
            continue
        per["vamp"].append(statistics.median(r.nanoseconds for r in runs) * 1e-3 / np.ceil(d * vamp.panda.resolution()))
        q0, q1, none = a[None].copy(), b[None].copy(), np.zeros((0, robot.dof))
        for name, c in checkers.items():
            per[name].append((timed(c.core.motions_valid, q0, q1, c.states_per_rad)
                              - timed(c.core.motions_valid, none, none, c.states_per_rad))
                             / np.ceil(d * c.states_per_rad) * 1e6)
    return {name: round(statistics.median(v), 3) if v else None for name, v in per.items()}


def keep(times: dict, key: str, res) -> None:
    """Our plan ``res`` (a ``PlanResult``, None where it was not planned) on both clocks: the Python
    call under ``<key>_s``, its own clock under ``<key>_own_s``."""
    times[f"{key}_s"].append(res.planning_time_s if res else np.nan)
    times[f"{key}_own_s"].append(res.search_time_s if res else np.nan)


def qsm_trees(data: Path) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    from prune_data.dataset_io import read_cylinders
    from prune_eval.collision import World

    out = []
    for path in sorted((data / "qsm_models").glob("*.txt")):
        start, axis, radius, _ = read_cylinders(path)
        world = World.from_cylinders(start, axis, radius)
        side = np.flatnonzero((radius >= 0.005) & (radius <= 0.025) & (np.linalg.norm(axis, axis=1) > 0.03))
        out.append((path.stem, world.capsules, start[side] + axis[side] / 3, axis[side]))
    return out


def orchard_trees(orchard: Path, limit: int) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    import pandas as pd

    from prune_data.treegraph import read_skeleton_parquet
    from prune_eval.collision import World

    out = []
    for tree in sorted(p for p in orchard.iterdir() if (p / "truth" / "skeleton.parquet").exists())[:limit]:
        skel = read_skeleton_parquet(tree / "truth" / "skeleton.parquet")
        origin = skel.xyz_m[0].copy()
        skel = dataclasses.replace(skel, xyz_m=skel.xyz_m - origin)
        cuts = pd.read_parquet(tree / "truth" / "cuts.parquet")
        world = World.from_skeleton(skel)
        out.append((tree.name, world.capsules, cuts[["x", "y", "z"]].to_numpy() - origin,
                    cuts[["nx", "ny", "nz"]].to_numpy()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="shared data folder (holds qsm_models/)")
    ap.add_argument("--orchard", type=Path, default=None, help="a `prune-data synth` orchard")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--per-base", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=5,
                    help="rounds per problem that every planner solved; times are each problem's median")
    ap.add_argument("--vamp", action="store_true", help="run VAMP beside ours (needs the vamp module; installs nothing)")
    ap.add_argument("--cage", type=int, default=0, help="with --vamp: trials of VAMP's sphere cage [default: none]")
    args = ap.parse_args()
    if args.cage and not args.vamp:
        sys.exit("--cage needs --vamp: the sphere cage compares ours with VAMP")
    if args.vamp:
        try:
            import vamp  # noqa: F401
        except ImportError:
            sys.exit("--vamp: the vamp module does not import; install the wheel into this environment "
                     "(pip install --no-deps ../shared/anchors/vamp/vamp_planner-*.whl)")

    from prune_eval.collision import CollisionChecker, World
    from prune_eval.ik.solvers import free_ik_farthest_from_limits
    from prune_eval.methods.pose_sampler import PoseSamplerConfig
    from prune_eval.plan.ompl_rrtc import plan_ompl_rrtc
    from prune_eval.plan.rrtc import RRTCConfig, plan_rrtc
    from prune_eval.plan.smooth import time_parameterize
    from prune_eval.poses import BasePoseConfig, base_poses, facing_theta, pose_generating

    # the poses these figures were measured at: 0.35 m off the model's box (the evaluator's own
    # step back from 0.10 m until the ready pose is clear; docs/evaluation.md, "Base poses")
    layout = BasePoseConfig(standoff_m=0.35)
    from prune_eval.robot import Q_READY_RAD, QDD_MAX_RAD_S2, SHOULDER_HEIGHT_M, load_robot
    from prune_eval.scene import Scene
    from prune_eval.servo import execute

    poses = PoseSamplerConfig()  # the evaluator's radii of the approach and cut poses
    per_base = args.per_base or (1 if args.quick else 3)
    timeout = 5.0 if args.quick else 30.0
    trees = qsm_trees(args.data)
    if args.orchard:
        trees += orchard_trees(args.orchard, 2 if args.quick else 6)
    if args.quick:
        trees = trees[:1] + trees[-1:]
    robot = load_robot()
    rng = np.random.default_rng(args.seed)
    console = Console(stderr=True)
    vamp_spheres = vamp_sphere_model(robot) if args.vamp else None
    vamp_search = search_settings("vamp")
    state_rng = np.random.default_rng(args.seed + 1)  # its own draws: the problems stay those of a run without --vamp
    rows, per_state = [], []
    for name, caps, cut_pos, cut_normal in trees:
        world = World(caps)
        lo, hi = world.aabb_m
        bases = base_poses(lo, hi, layout)
        for b, T_world_base in enumerate(bases[:2] if args.quick else bases):
            checker = CollisionChecker(world, T_world_base)
            venv = vamp_environment(caps, T_world_base, world.ground_z_m) if args.vamp else None
            vchecker = CollisionChecker(world, T_world_base, spheres=vamp_spheres) if args.vamp else None
            if args.vamp and b == 0:
                us = per_state_us({"ours": checker, "ours_vamp_spheres": vchecker}, venv, robot, state_rng)
                per_state.append({"tree": name, "capsules": len(caps), **us})
            shoulder = T_world_base[:3, 3] + [0, 0, SHOULDER_HEIGHT_M]
            near = np.flatnonzero(np.linalg.norm(cut_pos - shoulder, axis=1) < REACH_M)
            rng.shuffle(near)
            made = 0
            for c in near:
                if made >= per_base:
                    break
                t_c, v_c = cut_pos[c], cut_normal[c]
                theta = facing_theta(t_c, v_c, T_world_base[:3, 3])
                T_a = pose_generating(t_c, v_c, poses.r_approach_m, [theta])[0]
                T_c = pose_generating(t_c, v_c, poses.r_cut_m, [theta])[0]
                goal = free_ik_farthest_from_limits(checker, T_a, seed=int(c), robot=robot)
                if goal is None:
                    continue
                made += 1
                cfg = RRTCConfig(timeout_s=timeout, seed=int(c))
                if not rows and made == 1:
                    # load both planners' compiled code before the first timed problem
                    plan_rrtc(checker, Q_READY_RAD, goal[None], config=cfg)
                    plan_ompl_rrtc(checker, Q_READY_RAD, goal[None], config=cfg)
                    if venv is not None:
                        plan_vamp(venv, Q_READY_RAD, goal, stream=0)
                cfg_v = dataclasses.replace(cfg, **vamp_search)
                vec = plan_rrtc(checker, Q_READY_RAD, goal[None], config=cfg)
                vecv = plan_rrtc(checker, Q_READY_RAD, goal[None], config=cfg_v)
                omp = plan_ompl_rrtc(checker, Q_READY_RAD, goal[None], config=cfg)
                omd = plan_ompl_rrtc(checker, Q_READY_RAD, goal[None], config=cfg, direct_first=True)
                first = {"vec_s_first": vec.planning_time_s, "ompl_s_first": omp.planning_time_s,
                         "ompl_direct_s_first": omd.planning_time_s}
                times = collections.defaultdict(list, {"ompl_s": [omp.planning_time_s],
                                                       "ompl_direct_s": [omd.planning_time_s]})
                keep(times, "vec", vec)
                keep(times, "vecv", vecv)
                vamp_row = {}
                if venv is not None:
                    import vamp

                    stream = len(rows)
                    ends_ok = bool(vamp.panda.validate(np.asarray(Q_READY_RAD, np.float32), venv)) and bool(
                        vamp.panda.validate(np.asarray(goal, np.float32), venv))
                    none = {"solved": False, "s": np.nan, "wall_s": np.nan, "iterations": 0}
                    vp = plan_vamp(venv, Q_READY_RAD, goal, stream) if ends_ok else none
                    ends_ok_s = bool(vchecker.valid(np.vstack([Q_READY_RAD, goal])).all())
                    vs = plan_rrtc(vchecker, Q_READY_RAD, goal[None], config=cfg_v) if ends_ok_s else None
                    vamp_row = {"vamp_ends_valid": ends_ok, "vamp_solved": vp["solved"], "vamp_iter": vp["iterations"],
                                "vecs_ends_valid": ends_ok_s, "vecs_solved": bool(vs and vs.solved),
                                "vecs_iter": vs.iterations if vs else 0}
                    times["vamp_s"], times["vamp_wall_s"] = [vp["s"]], [vp["wall_s"]]
                    keep(times, "vecs", vs)
                # the first round runs on cold caches (the checker's grid was just built, IK ran in
                # between) and in a fixed order; further rounds, interleaved, time each planner that
                # solved the problem warm
                for _ in range(args.repeats - 1):
                    if vec.solved:
                        keep(times, "vec", plan_rrtc(checker, Q_READY_RAD, goal[None], config=cfg))
                    if vecv.solved:
                        keep(times, "vecv", plan_rrtc(checker, Q_READY_RAD, goal[None], config=cfg_v))
                    if omp.solved:
                        times["ompl_s"].append(plan_ompl_rrtc(checker, Q_READY_RAD, goal[None],
                                                              config=cfg).planning_time_s)
                    if omd.solved:
                        times["ompl_direct_s"].append(plan_ompl_rrtc(checker, Q_READY_RAD, goal[None], config=cfg,
                                                                     direct_first=True).planning_time_s)
                    if vamp_row.get("vamp_solved"):
                        vp = plan_vamp(venv, Q_READY_RAD, goal, stream)
                        times["vamp_s"].append(vp["s"])
                        times["vamp_wall_s"].append(vp["wall_s"])
                    if vamp_row.get("vecs_solved"):
                        keep(times, "vecs", plan_rrtc(vchecker, Q_READY_RAD, goal[None], config=cfg_v))
                pbs_status, converge = None, float("nan")
                if vec.solved:
                    traj = time_parameterize(vec.path_rad, robot.qd_max_rad_s, QDD_MAX_RAD_S2, dt_s=0.01,
                                             speed_fraction=0.5)
                    target = set(np.flatnonzero(world.cut_branch(t_c)).tolist())
                    with Scene(world, T_world_base) as scene:
                        ex = execute(scene, traj, T_c, t_c, target_capsules=target)
                    pbs_status, converge = ex.status.value, ex.converge_time_s
                rows.append({"tree": name, "base": b, "cut": int(c), "direct": vec.iterations == 0, "vec_solved": vec.solved,
                             "vec_iter": vec.iterations, "vecv_solved": vecv.solved, "ompl_solved": omp.solved, "ompl_vertices": omp.iterations,
                             "ompl_direct_solved": omd.solved, "pbs": pbs_status, "pbs_converge_s": converge,
                             **vamp_row, **first, **{k: statistics.median(v) for k, v in times.items()}})
            console.print(f"{name} base {b}: {made} problems")

    def rate(key, limit):
        # one try per problem: the first round's
        return float(np.mean([r[key + "_solved"] and r[key + "_s_first"] <= limit for r in rows])) if rows else float("nan")

    vec_t = [r["vec_s"] for r in rows if r["vec_solved"]]
    omp_t = [r["ompl_s"] for r in rows if r["ompl_solved"]]
    omd_t = [r["ompl_direct_s"] for r in rows if r["ompl_direct_solved"]]
    vec_first = [r["vec_s_first"] for r in rows if r["vec_solved"]]
    omp_first = [r["ompl_s_first"] for r in rows if r["ompl_solved"]]
    both = [(r["vec_s"], r["ompl_s"]) for r in rows if r["vec_solved"] and r["ompl_solved"]]
    pbs = [r["pbs"] for r in rows if r["pbs"] is not None]
    breakdown = collections.Counter(pbs)
    conv = [r["pbs_converge_s"] for r in rows if r["pbs"] == "success"]
    searched = [r for r in rows if not r["direct"]]
    paired = [(r["vec_s"], r["ompl_direct_s"]) for r in searched if r["vec_solved"] and r["ompl_direct_solved"]]
    # with VAMP: the problems both searched (neither solved it by the straight motion) and solved
    both_searched = [r for r in searched if r.get("vamp_solved") and r["vamp_iter"] > 0]
    vamp_pairs = [(r["vec_s"], r["vamp_s"], r["vamp_wall_s"]) for r in both_searched if r["vec_solved"]]
    vamp_pairs_v = [(r["vecv_s"], r["vamp_s"]) for r in both_searched if r["vecv_solved"]]
    spheres_searched = [r for r in rows
                        if r.get("vecs_solved") and r.get("vamp_solved") and r["vecs_iter"] > 0 and r["vamp_iter"] > 0]
    vamp_pairs_s = [(r["vecs_s"], r["vamp_s"]) for r in spheres_searched]
    # like for like: our planner's own clock (inside its compiled call) against VAMP's own clock
    vamp_own = {"": [(r["vec_own_s"], r["vamp_s"]) for r in both_searched if r["vec_solved"]],
                "_vamp_search": [(r["vecv_own_s"], r["vamp_s"]) for r in both_searched if r["vecv_solved"]],
                "_vamp_spheres": [(r["vecs_own_s"], r["vamp_s"]) for r in spheres_searched]}
    paired_v = [(r["vec_s"], r["vecv_s"]) for r in searched if r["vec_solved"] and r["vecv_solved"]]

    def per_config(key):
        values = [t[key] for t in per_state if t[key] is not None]
        return round(statistics.median(values), 3) if values else None

    def ms(values):
        return round(statistics.median(values) * 1e3, 4) if values else None

    result = {
        "problems": len(rows),
        "problems_searched": len(searched),
        # the headline: like for like (the same first step), paired per problem, on the problems that needed a search
        "speedup_searched_paired": round(statistics.median([o / v for v, o in paired]), 2) if paired else None,
        "median_ms_searched_ours": ms([v for v, _ in paired]),
        "median_ms_searched_ompl_python_callback": ms([o for _, o in paired]),
        "solve_rate_vec": round(rate("vec", timeout), 3),
        "solve_rate_ompl": round(rate("ompl", timeout), 3),
        "solve_rate_vec_1s": round(rate("vec", 1.0), 3),
        "solve_rate_ompl_1s": round(rate("ompl", 1.0), 3),
        "median_ms_vec": round(statistics.median(vec_t) * 1e3, 3) if vec_t else None,
        "median_ms_ompl": round(statistics.median(omp_t) * 1e3, 3) if omp_t else None,
        "p95_ms_vec": round(float(np.percentile(vec_t, 95)) * 1e3, 3) if vec_t else None,
        "p95_ms_ompl": round(float(np.percentile(omp_t, 95)) * 1e3, 3) if omp_t else None,
        "speedup_median": round(statistics.median(omp_t) / statistics.median(vec_t), 2) if vec_t and omp_t else None,
        "speedup_per_problem_median": round(statistics.median([o / v for v, o in both]), 2) if both else None,
        "solve_rate_ompl_direct_first": round(rate("ompl_direct", timeout), 3),
        "median_ms_ompl_direct_first": round(statistics.median(omd_t) * 1e3, 3) if omd_t else None,
        "speedup_median_direct_first": round(statistics.median(omd_t) / statistics.median(vec_t), 2)
        if vec_t and omd_t else None,
        "median_ms_vec_first_round": round(statistics.median(vec_first) * 1e3, 3) if vec_first else None,
        "median_ms_ompl_first_round": round(statistics.median(omp_first) * 1e3, 3) if omp_first else None,
        "speedup_median_first_round": round(statistics.median(omp_first) / statistics.median(vec_first), 2)
        if vec_first and omp_first else None,
        "repeats": args.repeats,
        "share_direct": round(float(np.mean([r["direct"] for r in rows])), 3) if rows else None,
        "median_ms_vec_searched": round(statistics.median([r["vec_s"] for r in rows if r["vec_solved"] and not r["direct"]]) * 1e3, 3)
        if any(r["vec_solved"] and not r["direct"] for r in rows) else None,
        "median_ms_ompl_searched": round(statistics.median([r["ompl_s"] for r in rows if r["ompl_solved"] and not r["direct"]]) * 1e3, 3)
        if any(r["ompl_solved"] and not r["direct"] for r in rows) else None,
        "median_ms_ompl_direct_first_searched": round(statistics.median(
            [r["ompl_direct_s"] for r in rows if r["ompl_direct_solved"] and not r["direct"]]) * 1e3, 3)
        if any(r["ompl_direct_solved"] and not r["direct"] for r in rows) else None,
        "median_iterations_vec": int(statistics.median([r["vec_iter"] for r in rows])) if rows else None,
        "solve_rate_vec_vamp_search": round(float(np.mean([r["vecv_solved"] for r in rows])), 3) if rows else None,
        "median_ms_searched_ours_vamp_search": ms([v for _, v in paired_v]),
        "ratio_searched_paired_vamp_search_over_ours": round(statistics.median([v / d for d, v in paired_v]), 3)
        if paired_v else None,
        "median_tree_vertices_ompl": int(statistics.median([r["ompl_vertices"] for r in rows])) if rows else None,
        **({
            "vamp_robot": "VAMP's Panda with the Franka hand (ours: Panda with the pruner)",
            "vamp_ends_invalid": sum(not r["vamp_ends_valid"] for r in rows),
            "solve_rate_vamp": round(float(np.mean([r["vamp_solved"] for r in rows])), 3) if rows else None,
            "problems_searched_vamp_paired": len(vamp_pairs),
            "median_ms_searched_ours_vamp_paired": ms([v for v, _, _ in vamp_pairs]),
            "median_ms_searched_vamp": ms([a for _, a, _ in vamp_pairs]),
            "median_ms_searched_vamp_python_call": ms([w for _, _, w in vamp_pairs]),
            "ratio_searched_paired_vamp_over_ours": round(statistics.median([a / v for v, a, _ in vamp_pairs]), 3)
            if vamp_pairs else None,
            "vamp_streams": f"one per problem, {VAMP_STREAM_STRIDE} samples apart",
            "problems_searched_vamp_paired_vamp_search": len(vamp_pairs_v),
            "median_ms_searched_ours_vamp_search_vamp_paired": ms([v for v, _ in vamp_pairs_v]),
            "median_ms_searched_vamp_paired_vamp_search": ms([a for _, a in vamp_pairs_v]),
            "ratio_searched_paired_vamp_over_ours_vamp_search": round(statistics.median([a / v for v, a in vamp_pairs_v]), 3)
            if vamp_pairs_v else None,
            "problems_searched_vamp_paired_vamp_spheres": len(vamp_pairs_s),
            "median_ms_searched_ours_vamp_spheres_vamp_paired": ms([v for v, _ in vamp_pairs_s]),
            "median_ms_searched_vamp_paired_vamp_spheres": ms([a for _, a in vamp_pairs_s]),
            "ratio_searched_paired_vamp_over_ours_vamp_spheres": round(statistics.median([a / v for v, a in vamp_pairs_s]), 3)
            if vamp_pairs_s else None,
            **{key: value for variant, pairs in vamp_own.items() for key, value in (
                (f"median_ms_searched_ours{variant}_vamp_paired_own_clock", ms([v for v, _ in pairs])),
                (f"ratio_searched_paired_vamp_over_ours{variant}_own_clock",
                 round(statistics.median([a / v for v, a in pairs]), 3) if pairs else None))},
            "us_per_config_ours": per_config("ours"),
            "us_per_config_ours_vamp_spheres": per_config("ours_vamp_spheres"),
            "us_per_config_vamp": per_config("vamp"),
            "us_per_config_by_tree": per_state,
        } if args.vamp else {}),
        **(cage_bench(args.cage, args.repeats, timeout, console) if args.cage else {}),
        "pbs_success_rate": round(breakdown["success"] / len(pbs), 3) if pbs else None,
        "pbs_failures": {k: v for k, v in breakdown.items() if k != "success"},
        "pbs_median_converge_s": round(statistics.median(conv), 2) if conv else None,
        "timeout_s": timeout,
        "machine": machine(),
        "quick": args.quick,
    }
    table = Table(title="Planning: our vectorized RRT-Connect vs OMPL's RRT-Connect through a Python callback "
                        "(our checker)" + (" and VAMP" if args.vamp else "") + ", and PBS")
    table.add_column("measure")
    table.add_column("value", justify="right")
    for key, value in result.items():
        if key != "machine":
            table.add_row(key, str(value))
    Console(width=200).print(table)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
