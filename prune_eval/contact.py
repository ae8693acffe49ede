"""The contact rule of execution: which touches stop the robot, and with what force.

Takes the contacts PyBullet reports at each checked configuration (``scene.Contact``), the
world's ``Bending`` table and a ``ContactConfig``; gives, configuration by configuration, the
contact that stops the robot (or none), the external force the robot feels, and every touch of
the execution with the largest force it reached (``Touch``).

Two rules (``ContactRule``):

- ``wrench``, the real robot's: "collision detection in real-world experiments is realized by
  checking the external wrench" (the paper, Section V). A touch of a pliable branch pushes it;
  its force is the branch's bending stiffness (``bending.Bending.stiffness_n_m``: a cantilever
  from its junction, tapered as the branch is) times the push, the distance the touching point of
  the robot has moved into the branch along the contact normal since it first touched it (at
  least the current penetration). The robot stops when the sum of the forces of all pliable
  contacts passes ``force_threshold_n`` (the sum bounds the magnitude of the resultant wrench), or
  at once on rigid wood (the trunk and leader, a branch at least ``rigid_diameter_m`` thick at its
  junction, wood the model gives no structure), the ground, the stand or itself.
- ``rigid``, the paper's simulation and the evaluator's earlier rule: any touch stops the robot.

Under both, the pruner may touch the branch being cut within ``allowed_radius_m`` of the cut (it
closes on it there). A touch that ends (the robot moved off the branch) releases its push: the
branch springs back.

Usage::

    tracker = ContactTracker(scene.world, ContactConfig(), target_capsules, cut_point_m, 0.05)
    stop = tracker.judge(scene.contacts(), frames_world)   # frames: robot.fk(q, T_world_base)[0]
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from prune_eval.bending import NO_BRANCH
from prune_eval.errors import PruneEvalError
from prune_eval.robot import FRAME_NAMES
from prune_eval.scene import Contact, Obstacle

FRAME_INDEX = {name: k for k, name in enumerate(FRAME_NAMES)}


class ContactRule(enum.Enum):
    WRENCH = "wrench"
    RIGID = "rigid"


CONTACT_CHOICES = tuple(r.value for r in ContactRule)


class TouchedPart(enum.Enum):
    """What a touch was of (``results.parquet``'s ``touched_part``)."""

    NONE = "none"
    PLIABLE = "pliable_branch"
    RIGID_WOOD = "rigid_wood"
    GROUND = "ground"
    STAND = "stand"
    SELF = "self"


_PART_OF_OBSTACLE = {Obstacle.GROUND: TouchedPart.GROUND, Obstacle.STAND: TouchedPart.STAND,
                     Obstacle.SELF: TouchedPart.SELF}


@dataclass(frozen=True)
class ContactConfig:
    """The contact rule and its parameters (sources in docs/evaluation.md).

    force_threshold_n: the external force at which the robot stops; 20 N is the Franka's
    Cartesian contact threshold as franka_ros ships it (``franka_control_node.yaml``,
    ``lower/upper_force_thresholds_nominal``). The paper gives no value.
    youngs_modulus_pa: of living branch wood along the grain; 2.5 GPa lies within the 0.7-4.6 GPa
    Cannell and Morgan (1987) measured on living branches with bark; the force is proportional to it.
    rigid_diameter_m: a branch at least this thick at its junction is rigid wood (a scaffold or a
    cut's parent that a robot cannot push aside).
    """

    rule: ContactRule = ContactRule.WRENCH
    force_threshold_n: float = 20.0
    youngs_modulus_pa: float = 2.5e9
    rigid_diameter_m: float = 0.03

    def __post_init__(self) -> None:
        if not isinstance(self.rule, ContactRule):
            try:
                object.__setattr__(self, "rule", ContactRule(self.rule))
            except ValueError:
                raise PruneEvalError(f"--contact must be one of {', '.join(CONTACT_CHOICES)}; got {self.rule!r}") from None
        for name in ("force_threshold_n", "youngs_modulus_pa", "rigid_diameter_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise PruneEvalError(f"contact {name} must be a positive number, got {v}")


def pliable_capsules(bending, config: ContactConfig) -> np.ndarray:
    """(M,) bool: the capsules of pliable wood: on a branch other than the leader with the trunk,
    thinner than ``config.rigid_diameter_m`` at its junction. The rest is rigid wood."""
    branch = bending.branch
    if len(bending.order) == 0:
        return np.zeros(len(branch), bool)
    b = np.where(branch == NO_BRANCH, 0, branch)
    base_d = 2 * bending.profile_radius_m[bending.profile_start[b]]
    return (branch != NO_BRANCH) & (bending.order[b] > 0) & (base_d < config.rigid_diameter_m)


@dataclass
class Touch:
    """One robot frame touching one obstacle during an execution, at its largest force."""

    frame: str
    obstacle: Obstacle
    index: int
    part: TouchedPart
    force_n: float
    push_m: float
    position_world_m: np.ndarray

    @property
    def text(self) -> str:
        what = f"{self.obstacle.value} {self.index}" if self.obstacle is Obstacle.TREE else self.obstacle.value
        force = f", {self.force_n:.3g} N" if np.isfinite(self.force_n) else ""
        return f"{self.frame} touched {what} ({self.part.value}{force})"


@dataclass(frozen=True)
class Stop:
    """The contact that stops the robot, what it touched and the external force then (N; NaN for a
    touch whose force is not modelled: rigid wood, the ground, the stand, the robot itself);
    ``by_force``: the summed force passed the threshold (the wrench rule's stop)."""

    contact: Contact
    part: TouchedPart
    force_n: float
    by_force: bool = False


@dataclass
class _Push:
    contact: Contact         # the touch as it began
    point_link: np.ndarray   # the robot's touching point, in its link's frame
    first_world: np.ndarray  # that point when the touch began
    direction: np.ndarray    # into the branch (minus the normal on it)
    depth0_m: float

    def now_m(self, T_world_link: np.ndarray) -> tuple[np.ndarray, float]:
        """Where the touching point is now, and how far it has pushed the branch."""
        now = T_world_link[:3, :3] @ self.point_link + T_world_link[:3, 3]
        return now, self.depth0_m + float((now - self.first_world) @ self.direction)


@dataclass
class ContactTracker:
    """The contacts of one execution, configuration after configuration (see the module's rules).

    A push is kept per (robot frame, branch): it carries on when the touch slides from one capsule
    of the branch to the next, and while the robot's touching point stays past where it first
    touched, even where the (static) branch no longer overlaps the robot (the robot went through
    where the branch was, so it bent it that far); it ends when the point comes back out or slides
    past the branch's tip. A branch pushed by several frames counts once, by its largest force.
    """

    world: object
    config: ContactConfig = field(default_factory=ContactConfig)
    target: frozenset = frozenset()
    cut_point_m: np.ndarray | None = None
    allowed_radius_m: float = 0.05
    touches: dict = field(default_factory=dict)
    force_n: float = 0.0
    """The external force at the configuration judged last, N."""
    max_force_n: float = 0.0
    _pushes: dict = field(default_factory=dict)

    @property
    def pushing(self) -> bool:
        """Whether a branch is still pushed (its touch may have ended, the push not)."""
        return bool(self._pushes)

    @cached_property
    def _pliable(self) -> np.ndarray:
        return pliable_capsules(self.world.bending, self.config)

    def part(self, c: Contact) -> TouchedPart:
        if c.obstacle is not Obstacle.TREE:
            return _PART_OF_OBSTACLE[c.obstacle]
        pliable = 0 <= c.index < len(self._pliable) and self._pliable[c.index]
        return TouchedPart.PLIABLE if pliable else TouchedPart.RIGID_WOOD

    def allowed(self, c: Contact) -> bool:
        return (c.frame == "pruner" and c.obstacle is Obstacle.TREE and c.index in self.target
                and self.cut_point_m is not None
                and np.linalg.norm(np.asarray(c.position_world) - self.cut_point_m) <= self.allowed_radius_m)

    def _stiffness(self, capsule: int, point: np.ndarray) -> float:
        return self.world.bending.stiffness_n_m(capsule, point, self.world.capsules,
                                                youngs_modulus_pa=self.config.youngs_modulus_pa)

    def _push_m(self, c: Contact, branch: int, frames_world: np.ndarray | None) -> float:
        depth = -float(c.distance_m)
        if frames_world is None:        # a configuration on its own: the push is the penetration
            return depth
        key = (c.frame, branch)
        T = frames_world[FRAME_INDEX[c.frame]]
        push = self._pushes.get(key)
        if push is None:
            p = np.asarray(c.position_world, np.float64)
            self._pushes[key] = _Push(c, np.linalg.solve(T[:3, :3], p - T[:3, 3]), p,
                                      -np.asarray(c.normal_world, np.float64), depth)
            return depth
        return max(depth, push.now_m(T)[1])

    def judge(self, contacts: list[Contact], frames_world: np.ndarray | None = None) -> Stop | None:
        """The contact that stops the robot at this configuration, or None.

        ``frames_world`` (F, 4, 4), the robot's frames there (``Robot.fk``), carries the pushes on
        from the configurations judged before; without it each push is the penetration alone.
        """
        bending = self.world.bending
        stop = None
        by_branch: dict[int, list[tuple[float, Contact]]] = {}
        touching = set()
        for c in contacts:
            if self.allowed(c):
                continue
            part = self.part(c)
            force, push = float("nan"), float("nan")
            if part is TouchedPart.PLIABLE:
                branch = int(bending.branch[c.index])
                k = self._stiffness(c.index, np.asarray(c.position_world))
                if np.isfinite(k):
                    touching.add((c.frame, branch))
                    push = self._push_m(c, branch, frames_world)
                    force = k * max(push, 0.0)
                    by_branch.setdefault(branch, []).append((force, c))
                else:
                    part = TouchedPart.RIGID_WOOD  # at the junction itself: the parent's wood
            self._note(c, part, force, push)
            if stop is None and (part is not TouchedPart.PLIABLE or self.config.rule is ContactRule.RIGID):
                stop = Stop(c, part, force)
        if frames_world is not None:
            for key, push in list(self._pushes.items()):
                if key in touching:
                    continue
                frame, branch = key
                now, depth = push.now_m(frames_world[FRAME_INDEX[frame]])
                lever = bending.lever_m(push.contact.index, now, self.world.capsules, clip=False)
                if depth <= 0 or not 0.0 < lever < bending.length_m(branch):
                    # the point came back out, or slid off the tip or back over the junction: it springs back
                    del self._pushes[key]
                    continue
                k = self._stiffness(push.contact.index, now)
                if not np.isfinite(k):
                    del self._pushes[key]  # moved back over the junction: the parent's wood, not this branch
                    continue
                # past where the branch was: it is bent that far, though the robot no longer overlaps it
                force = k * depth
                by_branch.setdefault(branch, []).append((force, push.contact))
                self._note(push.contact, TouchedPart.PLIABLE, force, depth)
        strongest = [max(v, key=lambda fc: fc[0]) for v in by_branch.values()]
        total = float(sum(f for f, _ in strongest))
        self.force_n = total
        self.max_force_n = max(self.max_force_n, total)
        if stop is None and total > self.config.force_threshold_n:
            stop = Stop(max(strongest, key=lambda fc: fc[0])[1], TouchedPart.PLIABLE, total, by_force=True)
        return stop

    def _note(self, c: Contact, part: TouchedPart, force: float, push: float) -> None:
        key = (c.frame, c.obstacle, c.index)
        old = self.touches.get(key)
        if old is None or (np.isfinite(force) and not force <= old.force_n):
            self.touches[key] = Touch(c.frame, c.obstacle, c.index, part, force, push,
                                      np.asarray(c.position_world, np.float64))
