"""Real tree geometry for the orchard simulator: trees read from cylinder models.

Takes a model file (CearLab QSM text, TreeQSM cylinder table, AdTree skeleton PLY: the
formats of :func:`prune_data.dataset_io.read_model`) and gives a
:class:`~prune_data.treegraph.Skeleton` standing at the origin, z up, posed by a yaw and a
small tilt, with ``meta["kind"]`` from branch order (0 leader, 1 lateral, 2+ shoot), and
the cuts a winter pruner makes on it:

- the rule engine's proposals for the ``model`` structure (water sprouts, crowded,
  inward and crossing shoots up to 1.5 cm in radius; see :mod:`prune_data.synth.rules`);
- whole subtrees removed at random (``Rule.RANDOM``): a branch of order 1 or more, between
  ``min_removed_m`` and ``max_removed_share`` of the tree's wood long, up to the hand
  pruner's radius, reaching past its collar cut, not inside or above another cut. Random
  removals make the truth hold cuts no rule of ours would choose, so that labelling and cut
  defining are not measured only on what the engine favours.

Usage::

    skel = posed_model(read_model(path), yaw_deg=30.0, tilt_deg=2.0, tilt_azimuth_deg=90.0)
    cuts = prune_model(skel, np.random.default_rng(0), max_cuts=10, random_cuts=2)
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from prune_data.synth.rules import Cut, Rule, RuleConfig, cuttable, place_cut, propose_cuts
from prune_data.synth.tree import KINDS
from prune_data.treegraph import Skeleton

MIN_REMOVED_M = 0.15
"""A random removal takes at least this much wood: a shorter twig is not a pruning decision."""
MAX_REMOVED_SHARE = 0.1
"""... and at most this share of the tree's wood: a scaffold is not cut with shears."""


def kinds_by_order(skel: Skeleton) -> np.ndarray:
    """Each vertex's kind (index into ``KINDS``) from its branch order: leader, lateral, shoot."""
    kind = np.zeros(skel.n_vertices, dtype=np.int8)
    for b in skel.branches():
        kind[b.vertices] = KINDS.index("leader" if b.order == 0 else "lateral" if b.order == 1 else "shoot")
    return kind


def posed_model(skel: Skeleton, *, yaw_deg: float, tilt_deg: float, tilt_azimuth_deg: float) -> Skeleton:
    """The model with its root at the origin, turned by ``yaw_deg`` about z and tilted by
    ``tilt_deg`` towards ``tilt_azimuth_deg``; kinds from branch order."""
    tilt_axis = np.array([-np.sin(np.radians(tilt_azimuth_deg)), np.cos(np.radians(tilt_azimuth_deg)), 0.0])
    R = Rotation.from_rotvec(np.radians(tilt_deg) * tilt_axis) * Rotation.from_euler("z", yaw_deg, degrees=True)
    xyz = R.apply(skel.xyz_m - skel.xyz_m[0])
    out = Skeleton(xyz_m=xyz, parent=skel.parent, radius_m=skel.radius_m)
    return dataclasses.replace(out, meta={"kind": kinds_by_order(out), "structure": "model"})


def prune_model(skel: Skeleton, rng: np.random.Generator, *, max_cuts: int, random_cuts: int) -> list[Cut]:
    """The rule engine's cuts (a random choice of them when there are more) and ``random_cuts``
    random subtree removals, ``max_cuts`` in all; no cut lies inside another's subtree."""
    config = RuleConfig.for_structure("model", max_cuts=10**6)
    proposed = propose_cuts(skel, config)
    n_rule = max(0, max_cuts - random_cuts)
    pick = sorted(rng.permutation(len(proposed))[:n_rule].tolist())
    cuts = [proposed[i] for i in pick]
    branches = skel.branches()
    taken = np.zeros(skel.n_vertices, dtype=bool)  # inside a removed subtree
    for c in cuts:
        taken[skel.subtree(int(branches[c.branch].vertices[0]))] = True
    total_m = float(skel.subtree_length_m[0])
    candidates = [b for b in branches if b.order >= 1
                  and MIN_REMOVED_M <= skel.subtree_length_m[b.vertices[0]] <= MAX_REMOVED_SHARE * total_m
                  and skel.radius_m[b.vertices[0]] <= config.max_branch_radius_m and cuttable(skel, b, config)]
    for i in rng.permutation(len(candidates)):
        if len(cuts) >= max_cuts or sum(c.rule is Rule.RANDOM for c in cuts) >= random_cuts:
            break
        b = candidates[i]
        sub = skel.subtree(int(b.vertices[0]))
        # neither inside a removed subtree nor holding one
        if taken[b.junction] or taken[sub].any():
            continue
        cuts.append(place_cut(skel, b, Rule.RANDOM, config))
        taken[sub] = True
    return cuts


def crown_half_extent(skel: Skeleton) -> np.ndarray:
    """Half the crown's extent in x and y about the root (2,), metres: the larger side of each."""
    d = skel.xyz_m[:, :2] - skel.xyz_m[0, :2]
    return np.maximum(np.abs(d.min(axis=0)), np.abs(d.max(axis=0)))
