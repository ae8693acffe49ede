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
    touch whose force is not modelled: rigid wood, the ground, the stand, the robot itself)."""

    contact: Contact
    part: TouchedPart
    force_n: float


@dataclass
class _Push:
    point_link: np.ndarray   # the robot's touching point, in its link's frame
    first_world: np.ndarray  # that point when the touch began
    direction: np.ndarray    # into the branch (minus the normal on it)
    depth0_m: float


@dataclass
class ContactTracker:
    """The contacts of one execution, configuration after configuration (see the module's rules)."""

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

    def part(self, c: Contact) -> TouchedPart:
        if c.obstacle is not Obstacle.TREE:
            return _PART_OF_OBSTACLE[c.obstacle]
        b = self.world.bending
        branch = int(b.branch[c.index]) if 0 <= c.index < len(b.branch) else NO_BRANCH
        if branch == NO_BRANCH or b.order[branch] == 0 or 2 * b.base_radius_m(c.index) >= self.config.rigid_diameter_m:
            return TouchedPart.RIGID_WOOD
        return TouchedPart.PLIABLE

    def allowed(self, c: Contact) -> bool:
        return (c.frame == "pruner" and c.obstacle is Obstacle.TREE and c.index in self.target
                and self.cut_point_m is not None
                and np.linalg.norm(np.asarray(c.position_world) - self.cut_point_m) <= self.allowed_radius_m)

    def _push_m(self, c: Contact, frames_world: np.ndarray | None) -> float:
        depth = -float(c.distance_m)
        key = (c.frame, c.index)
        if frames_world is None:        # a configuration on its own: the push is the penetration
            return depth
        T = frames_world[FRAME_INDEX[c.frame]]
        p = np.asarray(c.position_world, np.float64)
        push = self._pushes.get(key)
        if push is None:
            n = np.asarray(c.normal_world, np.float64)
            self._pushes[key] = _Push(np.linalg.solve(T[:3, :3], p - T[:3, 3]), p, -n, depth)
            return depth
        now = T[:3, :3] @ push.point_link + T[:3, 3]
        return max(depth, push.depth0_m + float((now - push.first_world) @ push.direction))

    def judge(self, contacts: list[Contact], frames_world: np.ndarray | None = None) -> Stop | None:
        """The contact that stops the robot at this configuration, or None.

        ``frames_world`` (F, 4, 4), the robot's frames there (``Robot.fk``), carries the pushes on
        from the configurations judged before; without it each push is the penetration alone.
        """
        stop = None
        forces: list[tuple[float, Contact]] = []
        seen = set()
        for c in contacts:
            if self.allowed(c):
                continue
            part = self.part(c)
            force, push = float("nan"), float("nan")
            if part is TouchedPart.PLIABLE:
                seen.add((c.frame, c.index))
                push = self._push_m(c, frames_world)
                k = self.world.bending.stiffness_n_m(c.index, np.asarray(c.position_world), self.world.capsules,
                                                     youngs_modulus_pa=self.config.youngs_modulus_pa)
                force = k * max(push, 0.0)
                forces.append((force, c))
            self._note(c, part, force, push)
            if stop is None and (part is not TouchedPart.PLIABLE or self.config.rule is ContactRule.RIGID):
                stop = Stop(c, part, force)
        for key in [k for k in self._pushes if k not in seen]:
            del self._pushes[key]  # the touch ended: the branch springs back
        total = float(sum(f for f, _ in forces))
        self.force_n = total
        self.max_force_n = max(self.max_force_n, total)
        if stop is None and total > self.config.force_threshold_n:
            strongest = max(forces, key=lambda fc: fc[0])[1]
            stop = Stop(strongest, TouchedPart.PLIABLE, total)
        return stop

    def _note(self, c: Contact, part: TouchedPart, force: float, push: float) -> None:
        key = (c.frame, c.obstacle, c.index)
        old = self.touches.get(key)
        if old is None or (np.isfinite(force) and not force <= old.force_n):
            self.touches[key] = Touch(c.frame, c.obstacle, c.index, part, force, push,
                                      np.asarray(c.position_world, np.float64))
