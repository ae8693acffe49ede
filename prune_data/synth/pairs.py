"""Random cylinder trees sampled as before/after scan pairs with known truth.

Takes a seed and a few size parameters and gives a :class:`ScanPair`: the before
and after point clouds (float64, world frame), the true per-point labels of the
before cloud (1 removed, 0 kept, 255 clutter) and the true ``T_before_after``.
Visibility is approximated by keeping the surface points that face one of the
campaign's scan positions; before and after use different scan positions, fresh
noise and a random rigid offset of the whole after scan.

Usage::

    pair = make_pair(seed=0)
    write_pair(pair, Path("example"))   # before.laz, after.laz, truth.npz
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from prune_data.io import write_json, write_points

LABEL_KEPT, LABEL_REMOVED, LABEL_CLUTTER = 0, 1, 255


@dataclass(frozen=True)
class CylinderTree:
    """Tapered cylinder segments: ``start``/``end`` (B, 3) m, ``radius_start``/``radius_end`` (B,) m,
    ``parent`` (B,) segment index (-1 at the trunk base), ``cut_t`` (B,) position along the segment
    past which it is removed (1.0 = not cut, 0.0 = wholly removed)."""

    start: np.ndarray
    end: np.ndarray
    radius_start: np.ndarray
    radius_end: np.ndarray
    parent: np.ndarray
    cut_t: np.ndarray


@dataclass(frozen=True)
class ScanPair:
    """A before/after pair with truth; ``labels_before`` (N,) uint8 in the order of ``before_world``."""

    before_world: np.ndarray
    after_world: np.ndarray
    labels_before: np.ndarray
    T_before_after: np.ndarray
    tree: CylinderTree
    cut_positions: np.ndarray


def _chain(rng, start, direction, length, r0, r1, parent, n_seg, droop):
    """A branch as ``n_seg`` segments bending downwards by ``droop`` radians over its length."""
    segs = []
    pos = np.asarray(start, float)
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    for k in range(n_seg):
        step = length / n_seg
        nxt = pos + d * step
        ra = r0 + (r1 - r0) * k / n_seg
        rb = r0 + (r1 - r0) * (k + 1) / n_seg
        segs.append((pos, nxt, ra, rb, parent))
        parent = -2  # placeholder: previous segment of this chain, resolved by the caller
        pos = nxt
        horiz = np.array([d[0], d[1], 0.0])
        bend = droop / n_seg + rng.normal(0, 0.05)
        axis = np.cross(d, [0, 0, 1]) if np.linalg.norm(horiz) > 1e-6 else np.array([1.0, 0, 0])
        axis /= np.linalg.norm(axis)
        d = Rotation.from_rotvec(-axis * bend).apply(d)
    return segs


def make_tree(rng: np.random.Generator, *, height_m: float = 2.4, n_laterals: int = 16, n_cuts: int = 4) -> CylinderTree:
    """A leader with laterals (random azimuth) and shoots on them; ``n_cuts`` branches are pruned."""
    rows: list[tuple] = []

    def add(segs):
        first = len(rows)
        for i, (a, b, ra, rb, par) in enumerate(segs):
            rows.append((a, b, ra, rb, first + i - 1 if par == -2 else par))
        return list(range(first, len(rows)))

    trunk_r = rng.uniform(0.02, 0.03)
    trunk = add(_chain(rng, [0, 0, 0], [rng.normal(0, 0.03), rng.normal(0, 0.03), 1], height_m, trunk_r, 0.006, -1, 8, 0.0))
    laterals = []
    heights = np.sort(rng.uniform(0.5, 0.92, n_laterals)) * height_m
    placed: list[tuple[float, float]] = []
    for h in heights:
        seg = trunk[min(int(h / height_m * len(trunk)), len(trunk) - 1)]
        a, b = rows[seg][0], rows[seg][1]
        t = (h - a[2]) / max(b[2] - a[2], 1e-9)
        base = a + np.clip(t, 0, 1) * (b - a)
        # Real laterals do not grow through each other: keep neighbours in height apart in azimuth.
        for _ in range(20):
            az = rng.uniform(0, 2 * np.pi)
            if all(abs(h - h2) > 0.08 or abs(np.angle(np.exp(1j * (az - az2)))) > np.radians(45) for h2, az2 in placed):
                break
        placed.append((h, az))
        elev = rng.uniform(0.1, 0.6)
        direction = [np.cos(az) * np.cos(elev), np.sin(az) * np.cos(elev), np.sin(elev)]
        length = rng.uniform(0.35, 0.9) * (1.15 - 0.6 * h / height_m)
        r0 = min(rng.uniform(0.006, 0.014), 0.7 * trunk_r)
        laterals.append(add(_chain(rng, base, direction, length, r0, 0.003, seg, 3, rng.uniform(0.2, 0.7))))
    for chain in laterals:
        for _ in range(rng.integers(0, 3)):
            seg = chain[rng.integers(0, len(chain))]
            a, b, ra, _, _ = rows[seg]
            base = a + rng.uniform(0.2, 0.9) * (b - a)
            axis = (b - a) / np.linalg.norm(b - a)
            side = np.cross(axis, rng.normal(size=3))
            side /= np.linalg.norm(side)
            direction = 0.6 * axis + side + [0, 0, rng.uniform(0, 0.8)]
            add(_chain(rng, base, direction, rng.uniform(0.1, 0.3), 0.6 * ra, 0.002, seg, 2, 0.2))

    start = np.array([r[0] for r in rows])
    end = np.array([r[1] for r in rows])
    radius_start = np.array([r[2] for r in rows])
    radius_end = np.array([r[3] for r in rows])
    parent = np.array([r[4] for r in rows], dtype=np.int64)
    cut_t = np.ones(len(rows))
    chain_roots = [c[0] for c in laterals]
    for root in rng.choice(chain_roots, size=min(n_cuts, len(chain_roots)), replace=False):
        collar_m = radius_start[parent[root]] + 0.02
        cut_t[root] = min(collar_m / np.linalg.norm(end[root] - start[root]), 0.5)
    for i in range(len(rows)):
        p = parent[i]
        if p >= 0 and cut_t[p] < 1.0:
            cut_t[i] = 0.0
    return CylinderTree(start, end, radius_start, radius_end, parent, cut_t)


def _sample_surface(rng, tree: CylinderTree, density_per_m2: float, scanners: np.ndarray, noise_m: float):
    """Points on the tree's surface facing a scanner; returns points and whether each lies past its segment's cut."""
    axis = tree.end - tree.start
    length = np.linalg.norm(axis, axis=1)
    area = 2 * np.pi * 0.5 * (tree.radius_start + tree.radius_end) * length
    counts = rng.poisson(area * density_per_m2)
    seg = np.repeat(np.arange(len(length)), counts)
    t = rng.uniform(0, 1, seg.size)
    phi = rng.uniform(0, 2 * np.pi, seg.size)
    a = axis / length[:, None]
    helper = np.where(np.abs(a[:, 2:3]) < 0.9, [[0, 0, 1.0]], [[1.0, 0, 0]])
    u = np.cross(a, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(a, u)
    normal = np.cos(phi)[:, None] * u[seg] + np.sin(phi)[:, None] * v[seg]
    radius = tree.radius_start[seg] + t * (tree.radius_end[seg] - tree.radius_start[seg])
    points = tree.start[seg] + t[:, None] * axis[seg] + radius[:, None] * normal
    facing = np.zeros(seg.size, dtype=bool)
    for s in scanners:
        facing |= ((s - points) * normal).sum(axis=1) > 0
    points = points + rng.normal(0, noise_m, points.shape)
    removed = t > tree.cut_t[seg]
    return points[facing], removed[facing]


def _clutter(rng, density_per_m2: float, noise_m: float, pole_xy: np.ndarray) -> np.ndarray:
    """Rough ground around the tree and one trellis pole."""
    n_ground = rng.poisson(9.0 * density_per_m2 * 0.05)
    xy = rng.uniform(-1.5, 1.5, (n_ground, 2))
    z = 0.02 * np.sin(2.0 * xy[:, 0]) * np.cos(1.5 * xy[:, 1]) + rng.normal(0, 0.008, n_ground) - 0.02
    ground = np.column_stack([xy, z])
    n_pole = rng.poisson(2 * np.pi * 0.04 * 2.6 * density_per_m2 * 0.2)
    phi = rng.uniform(0, 2 * np.pi, n_pole)
    hz = rng.uniform(0, 2.6, n_pole)
    pole = np.column_stack([pole_xy[0] + 0.04 * np.cos(phi), pole_xy[1] + 0.04 * np.sin(phi), hz])
    return np.concatenate([ground, pole]) + rng.normal(0, noise_m, (n_ground + n_pole, 3))


def _scanners(rng, n: int) -> np.ndarray:
    ang = rng.uniform(0, 2 * np.pi) + np.arange(n) * 2 * np.pi / n
    return np.column_stack([4 * np.cos(ang), 4 * np.sin(ang), np.full(n, 1.5)])


def random_misalignment(rng: np.random.Generator, *, max_yaw_deg=30.0, max_offset_m=0.5, max_tilt_deg=3.0) -> np.ndarray:
    """A rigid ``T_after_before``: yaw, tilt and offset of a re-scan within the given bounds."""
    yaw = rng.uniform(-max_yaw_deg, max_yaw_deg)
    tilt = rng.uniform(-max_tilt_deg, max_tilt_deg, 2)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("zyx", [yaw, tilt[0], tilt[1]], degrees=True).as_matrix()
    direction = rng.normal(size=3)
    T[:3, 3] = direction / np.linalg.norm(direction) * rng.uniform(0, max_offset_m)
    return T


def make_pair(
    seed: int = 0,
    *,
    density_per_m2: float = 40000.0,
    noise_m: float = 0.002,
    n_cuts: int = 4,
    n_laterals: int = 16,
    clutter: bool = True,
    origin_world: tuple[float, float, float] = (0.0, 0.0, 0.0),
    max_yaw_deg: float = 30.0,
    max_offset_m: float = 0.5,
    max_tilt_deg: float = 3.0,
    pole_distance_m: float = 0.8,
) -> ScanPair:
    """A pruned random tree scanned before and after; see the module docstring.

    ``density_per_m2`` is surface points per square metre before visibility (about half
    survive it); 40000 gives roughly 50k tree points.
    """
    rng = np.random.default_rng(seed)
    tree = make_tree(rng, n_cuts=n_cuts, n_laterals=n_laterals)
    pts_b, removed_b = _sample_surface(rng, tree, density_per_m2, _scanners(rng, 4), noise_m)
    pts_a, removed_a = _sample_surface(rng, tree, density_per_m2, _scanners(rng, 4), noise_m)
    pts_a = pts_a[~removed_a]
    labels = np.where(removed_b, LABEL_REMOVED, LABEL_KEPT).astype(np.uint8)
    if clutter:
        az = rng.uniform(0, 2 * np.pi)
        pole_xy = pole_distance_m * np.array([np.cos(az), np.sin(az)])
        clutter_b = _clutter(rng, density_per_m2, noise_m, pole_xy)
        clutter_a = _clutter(rng, density_per_m2, noise_m, pole_xy)
        pts_b = np.concatenate([pts_b, clutter_b])
        labels = np.concatenate([labels, np.full(len(clutter_b), LABEL_CLUTTER, np.uint8)])
        pts_a = np.concatenate([pts_a, clutter_a])
    T_after_before = random_misalignment(rng, max_yaw_deg=max_yaw_deg, max_offset_m=max_offset_m, max_tilt_deg=max_tilt_deg)
    pts_a = pts_a @ T_after_before[:3, :3].T + T_after_before[:3, 3]
    origin = np.asarray(origin_world, dtype=np.float64)
    # Both scans in the same world frame: T_before_after is conjugated by the origin shift.
    T_world = np.eye(4)
    T_world[:3, 3] = origin
    T_before_after = T_world @ np.linalg.inv(T_after_before) @ np.linalg.inv(T_world)
    cut_roots = np.flatnonzero((tree.cut_t > 0) & (tree.cut_t < 1))
    cut_positions = tree.start[cut_roots] + tree.cut_t[cut_roots, None] * (tree.end[cut_roots] - tree.start[cut_roots])
    return ScanPair(
        before_world=pts_b + origin,
        after_world=pts_a + origin,
        labels_before=labels,
        T_before_after=T_before_after,
        tree=tree,
        cut_positions=cut_positions + origin,
    )


def write_pair(pair: ScanPair, out_dir: Path, *, suffix: str = ".laz", overwrite: bool = False) -> dict[str, Path]:
    """Write ``before<suffix>``, ``after<suffix>``, ``truth.npz`` and ``truth.json`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {
        "before": out_dir / f"before{suffix}",
        "after": out_dir / f"after{suffix}",
        "truth": out_dir / "truth.npz",
        "truth_json": out_dir / "truth.json",
    }
    write_points(paths["before"], pair.before_world, overwrite=overwrite)
    write_points(paths["after"], pair.after_world, overwrite=overwrite)
    np.savez_compressed(paths["truth"], labels_before=pair.labels_before, T_before_after=pair.T_before_after)
    write_json(
        paths["truth_json"],
        {
            "T_before_after": pair.T_before_after.tolist(),
            "cut_positions_world": pair.cut_positions.tolist(),
            "counts": {
                "before": int(len(pair.labels_before)),
                "after": int(len(pair.after_world)),
                "removed": int((pair.labels_before == LABEL_REMOVED).sum()),
                "clutter": int((pair.labels_before == LABEL_CLUTTER).sum()),
            },
        },
        overwrite=overwrite,
    )
    return paths


def load_truth(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Labels and ``T_before_after`` from a ``truth.npz`` written by :func:`write_pair`."""
    with np.load(path) as data:
        return data["labels_before"], data["T_before_after"]


