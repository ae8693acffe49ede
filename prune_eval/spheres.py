"""The robot as spheres: spherization of its collision geometry, and the self-collision pairs.

Takes the convex collision pieces of the URDF (the link meshes, which PyBullet collides as their
convex hulls, and the pruner's boxes); gives spheres in the frame of their link that contain the
whole surface of every piece and stick out of it by at most a stated margin, and the link pairs
that are checked for self-collision. The result ships as ``assets/panda/spheres.json``;
``python -m prune_eval.spheres`` derives it again.

How (greedy set cover with a bounded stick-out): inside the convex hull of a piece, a sphere
centred at c with radius ``d_in(c) + margin``, where ``d_in`` is the distance from c to the hull's
boundary, sticks out of the hull by at most ``margin`` (it lies within ``margin`` of the inscribed
sphere). Among candidate centres on a grid inside the hull, repeatedly take the one whose sphere
covers most of the not yet covered surface samples, until every sample is covered; then grow every
radius by the sample spacing so that the surface between samples is covered too.

Usage::

    model = load_spheres()               # SphereModel: centres (S, 3) in link frames, radii, links
    python -m prune_eval.spheres         # derive spheres.json again from the URDF
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull

from prune_eval.errors import PruneEvalError
from prune_eval.robot import FRAME_NAMES, Q_READY_RAD, URDF_PATH, load_robot, origin_matrix
from prune_eval.shipped import ASSETS

SPHERES_PATH = ASSETS / "spheres.json"
MAX_MARGIN_M = 0.02
MIN_MARGIN_M = 0.006
SAMPLE_SPACING_M = 0.004


@dataclass(frozen=True)
class SphereModel:
    """Spheres of the robot, each fixed to one frame of ``FRAME_NAMES``.

    Attributes
    ----------
    center_link_m : (S, 3) float64
        Centres in the frame of their link, metres.
    radius_m : (S,) float64
    frame : (S,) int64
        Index into ``FRAME_NAMES``.
    self_pairs : (P, 2) int64
        Frame pairs checked for self-collision (others are adjacent or always touch).
    margin_m : dict
        Stated stick-out bound per frame name (margin plus sample spacing).
    """

    center_link_m: np.ndarray
    radius_m: np.ndarray
    frame: np.ndarray
    self_pairs: np.ndarray
    margin_m: dict

    def world(self, T_world_frames: np.ndarray) -> np.ndarray:
        """(S, 3) sphere centres in the world for one configuration's (F, 4, 4) frames."""
        T = T_world_frames[self.frame]
        return np.einsum("sij,sj->si", T[:, :3, :3], self.center_link_m) + T[:, :3, 3]


def read_obj_vertices(path: Path) -> np.ndarray:
    """(V, 3) vertex positions of a Wavefront OBJ file."""
    rows = [line.split()[1:4] for line in path.read_text().splitlines() if line.startswith("v ")]
    if not rows:
        raise PruneEvalError(f"{path}: no vertices")
    return np.array(rows, dtype=np.float64)


def collision_pieces(urdf_path: Path = URDF_PATH) -> list[tuple[int, np.ndarray]]:
    """Convex collision pieces as (frame index, (V, 3) vertices in that frame)."""
    root = ET.parse(urdf_path).getroot()
    pieces = []
    for link in root.findall("link"):
        name = link.get("name")
        if name not in FRAME_NAMES:
            continue
        for col in link.findall("collision"):
            T = origin_matrix(col.find("origin"))
            geom = col.find("geometry")
            if geom.find("mesh") is not None:
                verts = read_obj_vertices(urdf_path.parent / geom.find("mesh").get("filename"))
            elif geom.find("box") is not None:
                half = np.array([float(v) for v in geom.find("box").get("size").split()]) / 2
                corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
                verts = corners * half
            else:
                raise PruneEvalError(f"{urdf_path}: link {name} has a collision geometry other than mesh or box")
            pieces.append((FRAME_NAMES.index(name), verts @ T[:3, :3].T + T[:3, 3]))
    return pieces


def surface_samples(hull: ConvexHull, spacing_m: float) -> np.ndarray:
    """Points on the hull's surface, no farther than ``spacing_m`` from any surface point."""
    pts = [hull.points[hull.vertices]]
    for simplex in hull.simplices:
        a, b, c = hull.points[simplex]
        n = int(np.ceil(max(np.linalg.norm(b - a), np.linalg.norm(c - a), np.linalg.norm(c - b)) / spacing_m))
        if n < 2:
            continue
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        u, v = i[keep] / n, j[keep] / n
        pts.append(a + u[:, None] * (b - a) + v[:, None] * (c - a))
    return np.unique(np.round(np.vstack(pts), 9), axis=0)


def spherize(vertices: np.ndarray, *, margin_m: float, spacing_m: float = SAMPLE_SPACING_M) -> tuple[np.ndarray, np.ndarray]:
    """Spheres covering the convex hull of ``vertices``, sticking out by at most margin + spacing.

    Returns
    -------
    centers (K, 3), radii (K,)
    """
    hull = ConvexHull(vertices)
    surface = surface_samples(hull, spacing_m)
    normals, offsets = hull.equations[:, :3], hull.equations[:, 3]
    lo, hi = vertices.min(0), vertices.max(0)
    step = max(float((hi - lo).min()) / 8, 0.002)
    axes = [np.arange(lo[k] + step / 2, hi[k], step) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    depth = -(grid @ normals.T + offsets).max(axis=1)
    candidates, depth = grid[depth > 0], depth[depth > 0]
    if len(candidates) == 0:
        candidates = vertices.mean(0, keepdims=True)
        depth = -(candidates @ normals.T + offsets).max(axis=1).clip(0, None)
    radius = depth + margin_m
    covers = np.stack([((surface - c) ** 2).sum(1) <= r * r for c, r in zip(candidates, radius)])
    uncovered = np.ones(len(surface), bool)
    centers, radii = [], []
    while uncovered.any():
        gain = covers[:, uncovered].sum(1)
        best = int(np.argmax(gain))
        if gain[best] == 0:
            # a sliver the grid cannot reach within the margin: a small sphere on its first sample
            sliver = surface[np.flatnonzero(uncovered)[0]]
            centers.append(sliver)
            radii.append(spacing_m)
            uncovered &= np.linalg.norm(surface - sliver, axis=1) > spacing_m
            continue
        centers.append(candidates[best])
        radii.append(radius[best])
        uncovered &= ~covers[best]
    return np.array(centers), np.array(radii) + spacing_m


def piece_margin(vertices: np.ndarray) -> float:
    """Stick-out margin of one piece: half its thinnest extent, between 6 mm and 2 cm.

    Thin pieces (the blade and the anvil) get the small margin so that the jaw stays open; the
    arm's links get 2 cm, which keeps the model at a few dozen spheres per link.
    """
    thinnest = float((vertices.max(0) - vertices.min(0)).min())
    return float(np.clip(thinnest / 2, MIN_MARGIN_M, MAX_MARGIN_M))


def derive_spheres(*, n_samples: int = 20000, seed: int = 0) -> SphereModel:
    """Spherize every piece and choose the self-collision pairs.

    A frame pair is checked unless the frames are neighbours in the chain (they touch at the joint),
    their spheres touch at the ready pose or in more than 95 % of ``n_samples`` random
    configurations (they touch by construction, like link 5 and link 7 around the wrist), or their
    collision meshes touch in none of the samples (MoveIt's "never in collision" rule, with
    PyBullet's own mesh collision as the judge).
    """
    centers, radii, frames = [], [], []
    margins = {}
    for frame, verts in collision_pieces():
        margin = piece_margin(verts)
        c, r = spherize(verts, margin_m=margin)
        centers.append(c)
        radii.append(r)
        frames.append(np.full(len(r), frame))
        name = FRAME_NAMES[frame]
        margins[name] = max(margins.get(name, 0.0), margin + SAMPLE_SPACING_M)
    center, radius, frame = np.vstack(centers), np.concatenate(radii), np.concatenate(frames)
    robot = load_robot()
    rng = np.random.default_rng(seed)
    qs = np.vstack([Q_READY_RAD, robot.sample(n_samples, rng)])
    touching = _pair_touch_rate(robot, center, radius, frame, qs)
    mesh_touches = _mesh_touch_counts(qs[1:])
    with_spheres = np.unique(frame)
    pairs = []
    for a in with_spheres:
        for b in with_spheres:
            if b <= a + 1:
                continue
            t = touching[(a, b)]
            if t[0] or t[1:].mean() > 0.95 or mesh_touches.get((a, b), 0) == 0:
                continue
            pairs.append((a, b))
    return SphereModel(center, radius, frame, np.array(pairs, dtype=np.int64).reshape(-1, 2), margins)


def _mesh_touch_counts(qs: np.ndarray) -> dict:
    """How often each frame pair's collision meshes touch in PyBullet over configurations ``qs``."""
    import pybullet as pb

    client = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(URDF_PATH), useFixedBase=True, flags=pb.URDF_USE_SELF_COLLISION,
                           physicsClientId=client)
        counts: dict = {}
        for q in qs:
            for j, v in enumerate(q):
                pb.resetJointState(body, j, v, physicsClientId=client)
            pb.performCollisionDetection(physicsClientId=client)
            seen = set()
            for c in pb.getContactPoints(body, body, physicsClientId=client):
                if c[8] < 0:
                    # PyBullet numbers the base -1 and joint k's child link k
                    seen.add(tuple(sorted((c[3] + 1, c[4] + 1))))
            for pair in seen:
                counts[pair] = counts.get(pair, 0) + 1
        return counts
    finally:
        pb.disconnect(client)


def _pair_touch_rate(robot, center, radius, frame, qs) -> dict:
    """Per frame pair, (N,) bool: do any of their spheres touch in each configuration."""
    frames = robot.fk(qs)
    T = frames[:, frame]
    world = np.einsum("nsij,sj->nsi", T[..., :3, :3], center) + T[..., :3, 3]
    out = {}
    ids = np.unique(frame)
    for a in ids:
        for b in ids:
            if b <= a:
                continue
            ia, ib = np.flatnonzero(frame == a), np.flatnonzero(frame == b)
            d = np.linalg.norm(world[:, ia, None] - world[:, None, ib], axis=-1)
            out[(a, b)] = (d < radius[ia][:, None] + radius[ib][None]).any(axis=(1, 2))
    return out


def save_spheres(model: SphereModel, path: Path = SPHERES_PATH) -> None:
    data = {
        "frames": list(FRAME_NAMES),
        "stick_out_bound_m": model.margin_m,
        "spheres": [
            {"frame": FRAME_NAMES[f], "center_m": [round(float(v), 6) for v in c], "radius_m": round(float(r), 6)}
            for c, r, f in zip(model.center_link_m, model.radius_m, model.frame)
        ],
        "self_collision_pairs": [[FRAME_NAMES[a], FRAME_NAMES[b]] for a, b in model.self_pairs],
    }
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(path)


@lru_cache(maxsize=None)
def load_spheres(path: Path = SPHERES_PATH) -> SphereModel:
    """The shipped sphere model (cached)."""
    data = json.loads(Path(path).read_text())
    sph = data["spheres"]
    return SphereModel(
        np.array([s["center_m"] for s in sph], dtype=np.float64),
        np.array([s["radius_m"] for s in sph], dtype=np.float64),
        np.array([FRAME_NAMES.index(s["frame"]) for s in sph], dtype=np.int64),
        np.array([[FRAME_NAMES.index(a), FRAME_NAMES.index(b)] for a, b in data["self_collision_pairs"]],
                 dtype=np.int64).reshape(-1, 2),
        dict(data["stick_out_bound_m"]),
    )


if __name__ == "__main__":
    model = derive_spheres()
    save_spheres(model)
    print(f"{len(model.radius_m)} spheres, {len(model.self_pairs)} self-collision pairs -> {SPHERES_PATH}")
