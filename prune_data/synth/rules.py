"""The pruning rule engine: which branches a winter pruner removes, and where the cut goes.

Takes any :class:`~prune_data.treegraph.Skeleton` (a simulated tree, or a reconstructed
one: nothing here needs the simulator's own bookkeeping) and the tree's structure,
and gives a list of :class:`Cut`, each with the rule that chose it. Rules, in order
of precedence (a branch removed by one rule is not judged again):

``low_lateral``
    laterals growing from the leader below ``min_lateral_height_m``;
``thick_lateral``
    laterals thicker at their base than ``thick_ratio`` of the leader at the junction
    (1/2 for 2D walls, 1/3 for spindles);
``water_sprout``
    shoots on laterals standing within ``water_sprout_angle_deg`` of vertical;
``crowded``
    of two laterals on the same side (azimuth within ``crowded_azimuth_deg``) closer
    than ``crowded_distance_m`` along the leader, the thinner;
``inward``
    shoots growing back towards the leader;
``crossing``
    of two branches whose surfaces come within ``crossing_clearance_m``, the thinner.

Each cut lies on the removed branch just outside its collar: ``collar_m`` beyond the
parent's surface, with the normal along the branch. A branch that does not reach past that
cut by at least its own base radius (a piece no longer than it is thick is the collar's
stub, not a shoot) has no wood to remove outside its collar, and no rule takes it.

``rules`` names the rules that apply; ``max_branch_radius_m`` leaves thicker branches to
the saw. The ``model`` structure (a tree read from a cylinder model, of any training) applies
only the rules that judge young wood (water sprouts, crowded, inward, crossing) to branches
up to 1.5 cm in radius (a hand pruner's reach): the scaffold rules assume a central leader,
and QSM models floor every radius at 5 mm, which makes every lateral of a thin leader
"thick".

Usage::

    cuts = propose_cuts(skel, RuleConfig.for_structure("spindle"))
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from prune_data.errors import ConfigError
from prune_data.treegraph import Branch, Skeleton


class Rule(str, enum.Enum):
    LOW_LATERAL = "low_lateral"
    THICK_LATERAL = "thick_lateral"
    WATER_SPROUT = "water_sprout"
    CROWDED = "crowded"
    INWARD = "inward"
    CROSSING = "crossing"
    RANDOM = "random"
    """Not a rule of the engine: a whole subtree the simulator removes at random (``synth --models``)."""


RULE_STRUCTURES = ("2d", "spindle", "model")


@dataclass(frozen=True)
class RuleConfig:
    """Thresholds of the rules (metres, degrees); see the module docstring."""

    thick_ratio: float = 0.5
    min_lateral_height_m: float = 0.45
    water_sprout_angle_deg: float = 25.0
    water_sprout_min_length_m: float = 0.15
    crowded_distance_m: float = 0.08
    crowded_azimuth_deg: float = 30.0
    inward_cos: float = -0.5
    crossing_clearance_m: float = 0.005
    collar_m: float = 0.015
    max_cuts: int = 10
    rules: tuple[Rule, ...] = tuple(r for r in Rule if r is not Rule.RANDOM)
    max_branch_radius_m: float = float("inf")

    @classmethod
    def for_structure(cls, structure: str, **overrides) -> RuleConfig:
        if structure not in RULE_STRUCTURES:
            raise ConfigError(f"structure must be one of {', '.join(RULE_STRUCTURES)}, got {structure!r}")
        if structure == "model":
            base = {"rules": (Rule.WATER_SPROUT, Rule.CROWDED, Rule.INWARD, Rule.CROSSING), "max_branch_radius_m": 0.015}
        else:
            base = {"thick_ratio": 0.5 if structure == "2d" else 1.0 / 3.0}
        base.update(overrides)
        return cls(**base)


@dataclass(frozen=True)
class Cut:
    """A pruning cut.

    ``position_m`` (3,) on the branch axis, ``normal`` (3,) unit vector along the removed
    branch, ``radius_m`` of the branch there, ``vertex`` the first skeleton vertex past
    the cut, ``edge_t`` where the cut lies on the edge from ``vertex``'s parent (0..1),
    ``rule`` the rule that chose it, ``branch`` the index in ``Skeleton.branches()``.
    """

    position_m: np.ndarray
    normal: np.ndarray
    radius_m: float
    vertex: int
    edge_t: float
    rule: Rule
    branch: int


def _direction(skel: Skeleton, br: Branch, length_m: float = 0.15) -> np.ndarray:
    """Mean direction of the first ``length_m`` of a branch, from its junction."""
    start = skel.xyz_m[br.junction] if br.junction >= 0 else skel.xyz_m[br.vertices[0]]
    pts = skel.xyz_m[br.vertices]
    dist = np.linalg.norm(pts - start, axis=1)
    far = pts[min(int(np.searchsorted(dist, length_m)), len(pts) - 1)]
    d = far - start
    n = np.linalg.norm(d)
    return d / n if n > 0 else np.array([0.0, 0.0, 1.0])


def cuttable(skel: Skeleton, br: Branch, config: RuleConfig) -> bool:
    """Whether ``br`` reaches past its collar cut (parent radius + ``collar_m`` from the
    junction, along the branch) by at least its base radius, so that the cut removes wood."""
    if br.junction < 0:
        return False
    chain = skel.xyz_m[np.concatenate([[br.junction], br.vertices])]
    reach_m = _cut_offset_m(skel, br, config) + skel.radius_m[br.vertices[0]]
    return float(np.linalg.norm(np.diff(chain, axis=0), axis=1).sum()) >= reach_m


def _cut_offset_m(skel: Skeleton, br: Branch, config: RuleConfig) -> float:
    """How far along ``br`` from its junction its cut lies: the parent's radius plus ``collar_m``."""
    return float(skel.radius_m[br.junction]) + config.collar_m


def place_cut(skel: Skeleton, br: Branch, rule: Rule, config: RuleConfig) -> Cut:
    """Cut ``br`` just outside its collar: parent radius + ``collar_m`` from the junction."""
    j = br.junction
    want = _cut_offset_m(skel, br, config)
    prev = skel.xyz_m[j]
    travelled = 0.0
    for k, v in enumerate(br.vertices):
        seg = skel.xyz_m[v] - prev
        L = float(np.linalg.norm(seg))
        if travelled + L >= want or k == len(br.vertices) - 1:
            t = float(np.clip((want - travelled) / L, 0.0, 1.0)) if L > 0 else 1.0
            pos = prev + t * seg
            normal = seg / L if L > 0 else _direction(skel, br)
            r_start = skel.radius_m[j] if k > 0 else skel.radius_m[v]
            r_prev = skel.radius_m[br.vertices[k - 1]] if k > 0 else r_start
            radius = (1 - t) * r_prev + t * skel.radius_m[v]
            return Cut(pos, normal, float(radius), int(v), t, rule, br.index)
        travelled += L
        prev = skel.xyz_m[v]
    raise AssertionError("unreachable: a branch has at least one vertex")


def propose_cuts(skel: Skeleton, config: RuleConfig) -> list[Cut]:
    """Apply the rules in order of precedence; at most ``config.max_cuts`` cuts."""
    branches = skel.branches()
    if not branches:
        return []
    leader = branches[0]
    root_z = skel.xyz_m[0, 2]
    laterals = [b for b in branches if b.parent_branch == leader.index]
    shoots = [b for b in branches if b.order >= 2]
    removed_branch = np.zeros(len(branches), dtype=bool)
    chosen: list[tuple[Branch, Rule]] = []

    def is_removed(b: Branch) -> bool:
        p = b.index
        while p >= 0:
            if removed_branch[p]:
                return True
            p = branches[p].parent_branch
        return False

    def take(b: Branch, rule: Rule) -> None:
        if (rule in config.rules and skel.radius_m[b.vertices[0]] <= config.max_branch_radius_m and not is_removed(b)
                and cuttable(skel, b, config)):
            removed_branch[b.index] = True
            chosen.append((b, rule))

    for b in laterals:
        if skel.xyz_m[b.junction, 2] - root_z < config.min_lateral_height_m:
            take(b, Rule.LOW_LATERAL)
    for b in laterals:
        if skel.radius_m[b.vertices[0]] > config.thick_ratio * skel.radius_m[b.junction]:
            take(b, Rule.THICK_LATERAL)
    cos_sprout = np.cos(np.radians(config.water_sprout_angle_deg))
    for b in shoots:
        length = skel.subtree_length_m[b.vertices[0]]
        if _direction(skel, b, 0.3)[2] > cos_sprout and length >= config.water_sprout_min_length_m:
            take(b, Rule.WATER_SPROUT)
    kept_laterals = sorted((b for b in laterals if not is_removed(b)), key=lambda b: skel.xyz_m[b.junction, 2])
    for a, c in zip(kept_laterals, kept_laterals[1:]):
        dz = skel.xyz_m[c.junction, 2] - skel.xyz_m[a.junction, 2]
        da, dc = _direction(skel, a), _direction(skel, c)
        az = np.degrees(abs(np.angle(np.exp(1j * (np.arctan2(da[1], da[0]) - np.arctan2(dc[1], dc[0]))))))
        if dz < config.crowded_distance_m and az < config.crowded_azimuth_deg:
            take(min((a, c), key=lambda b: skel.radius_m[b.vertices[0]]), Rule.CROWDED)
    axis_xy = skel.xyz_m[leader.vertices, :2].mean(axis=0)
    for b in shoots:
        radial = skel.xyz_m[b.junction, :2] - axis_xy
        d = _direction(skel, b)[:2]
        if np.linalg.norm(radial) > 1e-6 and np.linalg.norm(d) > 1e-6:
            if (radial / np.linalg.norm(radial)) @ (d / np.linalg.norm(d)) < config.inward_cos:
                take(b, Rule.INWARD)
    for b in _crossing(skel, branches, config, is_removed):
        take(b, Rule.CROSSING)
    return [place_cut(skel, b, rule, config) for b, rule in chosen[: config.max_cuts]]


def _crossing(skel: Skeleton, branches: list[Branch], config: RuleConfig, is_removed) -> list[Branch]:
    """The thinner of each pair of non-adjacent branches whose surfaces come too close."""
    owner = np.full(skel.n_vertices, -1)
    for b in branches:
        owner[b.vertices] = b.index
    live = np.array([b.order >= 1 and not is_removed(b) for b in branches])
    idx = np.flatnonzero(live[owner])
    if idx.size < 2:
        return []
    pts = skel.xyz_m[idx]
    reach = 2 * float(skel.radius_m.max()) + config.crossing_clearance_m
    out: list[Branch] = []
    seen: set[tuple[int, int]] = set()
    for i, j in cKDTree(pts).query_pairs(reach, output_type="ndarray"):
        u, v = idx[i], idx[j]
        bu, bv = owner[u], owner[v]
        if bu == bv or branches[bu].parent_branch == bv or branches[bv].parent_branch == bu:
            continue
        gap = np.linalg.norm(skel.xyz_m[u] - skel.xyz_m[v]) - skel.radius_m[u] - skel.radius_m[v]
        key = (min(bu, bv), max(bu, bv))
        if gap < config.crossing_clearance_m and key not in seen:
            seen.add(key)
            out.append(min((branches[bu], branches[bv]), key=lambda b: skel.radius_m[b.vertices[0]]))
    return out
