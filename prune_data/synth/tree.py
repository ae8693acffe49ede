"""Procedural apple trees in the paper's two architectures, with pipe-model radii.

Takes a seed, a structure (``2d``: a planar fruiting wall, laterals trained into the
row plane x-z; ``spindle``: a central leader with laterals all round, shortening
towards the top) and a :class:`Variety`, and gives a :class:`~prune_data.treegraph.Skeleton`
standing at the origin, z up, with ``meta["kind"]`` naming each vertex's branch kind
(leader, lateral, shoot, water_sprout).

Sizes follow winter apple trees: 2 to 3.5 m tall, trunk 3 to 6 cm across, laterals
1 to 3 cm, one-year shoots down to about 4 mm. Radii come from the pipe model: the
radius to the power 2.5 at a vertex is the sum over its children plus a term
proportional to the wood it carries, scaled so that the trunk base has the drawn diameter and the
tips 4 mm. Branches bend gently at random and droop under gravity.

Usage::

    skel = make_tree(np.random.default_rng(0), "spindle", VARIETIES["elshof"])
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from prune_data.errors import ConfigError
from prune_data.treegraph import Skeleton

STRUCTURES = ("2d", "spindle")
KINDS = ("leader", "lateral", "shoot", "water_sprout")
TIP_RADIUS_M = 0.002
LEADER_WEIGHT = 12.0
STRONG_WEIGHT = 6.0
PIPE_EXPONENT = 2.5
"""Junction rule r_parent^e = sum r_child^e. The strict pipe model (e = 2) makes the
laterals of a 20-lateral leader 4 mm thick; measured apple trees need e between 2 and 3
(Murray's law is 3), and 2.5 gives the 1 to 3 cm laterals of real winter trees."""


@dataclass(frozen=True)
class Variety:
    """Growth parameters of a cultivar (metres, degrees).

    ``vigour`` is the chance that a lateral grows strong (about three times the wood),
    the raw material of the thick-lateral rule; ``inward_chance`` the chance that a
    shoot turns back towards the leader.
    """

    name: str
    height_m: tuple[float, float] = (2.3, 3.2)
    trunk_diameter_m: tuple[float, float] = (0.035, 0.055)
    first_lateral_m: tuple[float, float] = (0.35, 0.65)
    lateral_spacing_m: float = 0.13
    lateral_length_m: tuple[float, float] = (0.45, 1.0)
    branch_angle_deg: tuple[float, float] = (55.0, 80.0)
    droop_rad: float = 0.5
    shoots_per_m: float = 4.0
    shoot_length_m: tuple[float, float] = (0.08, 0.3)
    water_sprouts: tuple[int, int] = (1, 3)
    vigour: float = 0.15
    inward_chance: float = 0.06


VARIETIES = {
    "elshof": Variety("elshof"),
    "gaia": Variety(
        "gaia", height_m=(2.1, 2.9), trunk_diameter_m=(0.03, 0.05), lateral_spacing_m=0.11,
        lateral_length_m=(0.35, 0.8), branch_angle_deg=(50.0, 75.0), droop_rad=0.35,
        shoots_per_m=5.0, vigour=0.12,
    ),
}


class _Builder:
    def __init__(self) -> None:
        self.xyz: list[np.ndarray] = []
        self.parent: list[int] = []
        self.kind: list[int] = []
        self.weight: list[float] = []

    def chain(self, rng, start_vertex: int, direction, length_m: float, kind: str, *, step_m: float,
              droop_rad: float, wiggle_deg: float, up_pull: float = 0.0, weight: float = 1.0) -> list[int]:
        d = np.asarray(direction, float)
        d /= np.linalg.norm(d)
        n = max(2, int(round(length_m / step_m)))
        pos = self.xyz[start_vertex] if start_vertex >= 0 else np.zeros(3)
        prev, out = start_vertex, []
        for _ in range(n):
            pos = pos + d * (length_m / n)
            self.xyz.append(pos)
            self.parent.append(prev)
            self.kind.append(KINDS.index(kind))
            self.weight.append(weight)
            prev = len(self.xyz) - 1
            out.append(prev)
            axis = rng.normal(size=3)
            axis -= axis @ d * d
            d = Rotation.from_rotvec(axis / (np.linalg.norm(axis) + 1e-12) * np.radians(rng.normal(0, wiggle_deg))).apply(d)
            horiz = np.cross(d, [0.0, 0.0, 1.0])
            if droop_rad and np.linalg.norm(horiz) > 1e-6:
                d = Rotation.from_rotvec(horiz / np.linalg.norm(horiz) * -droop_rad / n).apply(d)
            if up_pull:
                d = d + up_pull * np.array([0.0, 0.0, 1.0])
            d /= np.linalg.norm(d)
        return out


def _pipe_radii(parent: np.ndarray, xyz: np.ndarray, weight: np.ndarray, base_radius_m: float) -> np.ndarray:
    """Pipe-model radii, ``r(v)**PIPE_EXPONENT = sum over children + wood term``, tips at TIP_RADIUS_M.

    The wood term (weighted branch length carried) makes branches taper between
    junctions; its factor is solved so that the root gets ``base_radius_m``.
    """
    v = len(parent)
    edge = np.zeros(v)
    edge[1:] = np.linalg.norm(xyz[1:] - xyz[parent[1:]], axis=1)
    has_child = np.zeros(v, bool)
    has_child[parent[1:]] = True
    s_tip = TIP_RADIUS_M**PIPE_EXPONENT
    tips_below = np.where(has_child, 0.0, weight)
    wood = edge * weight
    wood_below = wood.copy()
    for u in range(v - 1, 0, -1):
        tips_below[parent[u]] += tips_below[u]
        wood_below[parent[u]] += wood_below[u]
    s_base = base_radius_m**PIPE_EXPONENT
    alpha = max(s_base - s_tip * tips_below[0], 0.1 * s_base) / max(wood_below[0], 1e-12)
    size = s_tip * tips_below + alpha * (wood_below - wood)
    size *= s_base / size[0]
    return np.maximum(size, s_tip) ** (1.0 / PIPE_EXPONENT)


def make_tree(rng: np.random.Generator, structure: str, variety: Variety) -> Skeleton:
    """Grow one tree; see the module docstring."""
    if structure not in STRUCTURES:
        raise ConfigError(f"structure must be one of {', '.join(STRUCTURES)}, got {structure!r}")
    b = _Builder()
    height = rng.uniform(*variety.height_m)
    b.xyz.append(np.zeros(3))
    b.parent.append(-1)
    b.kind.append(0)
    b.weight.append(1.0)
    # The leader carries more wood per metre than a lateral: it is several years older.
    leader = b.chain(rng, 0, [rng.normal(0, 0.03), rng.normal(0, 0.03), 1.0], height, "leader",
                     step_m=0.05, droop_rad=0.0, wiggle_deg=2.0, up_pull=0.15, weight=LEADER_WEIGHT)
    leader_z = np.array([b.xyz[v][2] for v in leader])

    laterals: list[list[int]] = []
    z = rng.uniform(*variety.first_lateral_m)
    k = 0
    phase = rng.uniform(0, 2 * np.pi)
    while z < 0.9 * height:
        j = leader[int(np.argmin(np.abs(leader_z - z)))]
        frac = z / height
        if structure == "2d":
            side = 1.0 if k % 2 == 0 else -1.0
            az = (0.0 if side > 0 else np.pi) + np.radians(rng.normal(0, 12))
            length = rng.uniform(*variety.lateral_length_m) * (1.0 - 0.35 * frac)
        else:
            az = phase + k * np.radians(137.5) + np.radians(rng.normal(0, 10))
            length = rng.uniform(*variety.lateral_length_m) * max(1.05 - frac, 0.2)
        angle = np.radians(rng.uniform(*variety.branch_angle_deg))
        direction = [np.sin(angle) * np.cos(az), np.sin(angle) * np.sin(az), np.cos(angle)]
        strong = rng.random() < variety.vigour
        laterals.append(b.chain(rng, j, direction, length * (1.2 if strong else 1.0), "lateral", step_m=0.04,
                                droop_rad=variety.droop_rad, wiggle_deg=3.0, weight=STRONG_WEIGHT if strong else 1.0))
        z += rng.exponential(variety.lateral_spacing_m * 0.7) + 0.3 * variety.lateral_spacing_m
        k += 1

    n_sprouts = rng.integers(variety.water_sprouts[0], variety.water_sprouts[1] + 1)
    sprout_hosts = set(rng.choice(len(laterals), size=min(n_sprouts, len(laterals)), replace=False).tolist()) if laterals else set()
    for li, lat in enumerate(laterals):
        lat_len = 0.04 * len(lat)
        n_shoots = rng.poisson(variety.shoots_per_m * lat_len)
        for _ in range(n_shoots):
            v = lat[rng.integers(1, len(lat))] if len(lat) > 1 else lat[0]
            axis = b.xyz[v] - b.xyz[b.parent[v]]
            axis /= np.linalg.norm(axis)
            side = np.cross(axis, rng.normal(size=3))
            side /= np.linalg.norm(side)
            direction = 0.5 * axis + side + [0, 0, rng.uniform(0.0, 0.6)]
            if rng.random() < variety.inward_chance:
                radial = np.array([b.xyz[v][0], b.xyz[v][1], 0.0])
                direction = -radial / (np.linalg.norm(radial) + 1e-9) + [0, 0, 0.2]
            b.chain(rng, v, direction, rng.uniform(*variety.shoot_length_m), "shoot", step_m=0.03,
                    droop_rad=0.15, wiggle_deg=4.0)
        if li in sprout_hosts and len(lat) > 3:
            v = lat[rng.integers(1, len(lat) - 1)]
            b.chain(rng, v, [rng.normal(0, 0.1), rng.normal(0, 0.1), 1.0], rng.uniform(0.3, 0.7), "water_sprout",
                    step_m=0.04, droop_rad=0.0, wiggle_deg=2.0, up_pull=0.2, weight=1.5)

    xyz = np.asarray(b.xyz)
    parent = np.asarray(b.parent, dtype=np.int64)
    radius = _pipe_radii(parent, xyz, np.asarray(b.weight), 0.5 * rng.uniform(*variety.trunk_diameter_m))
    return Skeleton(xyz_m=xyz, parent=parent, radius_m=radius,
                    meta={"kind": np.asarray(b.kind, dtype=np.int8), "structure": structure, "variety": variety.name,
                          "height_m": float(height)})
