"""A method: a composition of stage configs; the paper's seven methods and ours (DESIGN.md section 5).

Takes nothing; gives ``MethodConfig`` (one config per stage of a trial: pose sampler, IK, cost,
pre-check, planner, executor, contact rule), ``METHODS`` (the methods by name) and the functions
that make one with overrides (``method_config``) or read one back from ``config.json``
(``method_from_dict``, which also reads the flat layout of runs from before the stages).

Adding a method means composing stage configs::

    METHODS["mine"] = MethodConfig("mine", ik=IKConfig(IKMode.ANALYTIC), precheck=PreCheckConfig(PreCheckMode.SPHERES))
    method_config("holistic", **{"planner.timeout_s": 5.0})
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

from prune_eval.contact import ContactConfig, ContactRule
from prune_eval.errors import PruneEvalError
from prune_eval.methods.cost import CostConfig
from prune_eval.methods.executor import ExecutorConfig
from prune_eval.methods.ik_stage import IKConfig, IKMode
from prune_eval.methods.planner import PlannerConfig, PlannerName
from prune_eval.methods.pose_sampler import PoseMode, PoseSamplerConfig
from prune_eval.methods.precheck import PreCheckConfig, PreCheckMode


@dataclass(frozen=True)
class MethodConfig:
    """One method: the paper's choices where it gives them (timeout 30 s), ours elsewhere.

    poses: where the pruner's approach and cut poses lie (``pose_sampler``); ik: the solver and
    its set size (``ik_stage``); cost: what the cost collides against and which shoots are soft
    (``cost``); precheck: the approach's dry runs before planning (``precheck``); planner: the
    planner, the timeout and the fallback candidates (``planner``); executor: how the plan and the
    cut are driven (``executor``); contact: what a touch of the tree means in execution and in the
    dry runs (``prune_eval.contact``): ``wrench``, the real robot's, by default; ``rigid``, the
    paper's simulation.
    """

    name: str
    poses: PoseSamplerConfig = field(default_factory=PoseSamplerConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    precheck: PreCheckConfig = field(default_factory=PreCheckConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)

    @property
    def two_stage(self) -> bool:
        """Whether the plan ends at the approach pose (then PBS to the cut), not at the cut."""
        return self.executor.two_stage


_FACING = PoseSamplerConfig(mode=PoseMode.ONE)
_TRACIK = IKConfig(mode=IKMode.TRACIK)
_OMPL = PlannerConfig(name=PlannerName.OMPL)
_STRAIGHT = ExecutorConfig(two_stage=False)

METHODS: dict[str, MethodConfig] = {
    "ompl-rrtc": MethodConfig("ompl-rrtc", _FACING, _TRACIK, planner=_OMPL, executor=_STRAIGHT),
    "ompl-rrtc-pbs": MethodConfig("ompl-rrtc-pbs", _FACING, _TRACIK, planner=_OMPL),
    "vamp-rrtc": MethodConfig("vamp-rrtc", _FACING, _TRACIK, executor=_STRAIGHT),
    "vamp-rrtc-pbs": MethodConfig("vamp-rrtc-pbs", _FACING, _TRACIK),
    "ae1": MethodConfig("ae1", _FACING),
    "ae2": MethodConfig("ae2", ik=_TRACIK),
    "holistic": MethodConfig("holistic"),
    # holistic-plus solves IK analytically: the same success as with the flow at a fifteenth of its
    # IK time (docs/results.md); the paper's methods keep IKFlow
    "holistic-plus": MethodConfig(
        "holistic-plus", PoseSamplerConfig(widen=True, tilt_deg=15.0), IKConfig(IKMode.ANALYTIC),
        cost=CostConfig(leftovers=True, soft_diameter_m=0.012),
        precheck=PreCheckConfig(PreCheckMode.EXACT, servo=True), planner=PlannerConfig(fallback=5),
        executor=ExecutorConfig(reobserve=True)),
}
PAPER_METHODS = ("ompl-rrtc", "ompl-rrtc-pbs", "vamp-rrtc", "vamp-rrtc-pbs", "ae1", "ae2", "holistic")

STAGES = tuple(f.name for f in fields(MethodConfig) if f.name != "name")
"""The stages of a method, in the order a trial runs them (the contact rule runs through execution)."""

FLAT_SETTINGS = {
    "pose_mode": "poses.mode", "r_approach_m": "poses.r_approach_m", "r_cut_m": "poses.r_cut_m",
    "n_theta": "poses.n_theta", "widen": "poses.widen", "tilt_deg": "poses.tilt_deg", "ik": "ik.mode",
    "ik_set": "ik.ik_set", "tracik_seeds": "ik.tracik_seeds", "leftovers": "cost.leftovers",
    "soft_diameter_m": "cost.soft_diameter_m", "planner": "planner.name", "timeout_s": "planner.timeout_s",
    "fallback": "planner.fallback", "range_rad": "planner.range_rad", "approach": "executor.two_stage",
    "speed_fraction": "executor.speed_fraction", "reobserve": "executor.reobserve", "servo": "executor.servo",
}
"""The flat settings of runs from before the stages (config.json's "method" and "overrides"), as stage.setting."""


def settings() -> list[str]:
    """Every setting a method has, as ``stage.setting``."""
    default = MethodConfig("default")
    return [f"{stage}.{f.name}" for stage in STAGES for f in fields(getattr(default, stage))]


def method_config(name: str, **overrides) -> MethodConfig:
    """The named method's config with overrides: a stage by name (``ik=IKConfig(...)``) or one
    setting as ``stage.setting`` (``**{"planner.timeout_s": 5.0}``); a clear error lists the
    valid names."""
    if name not in METHODS:
        raise PruneEvalError(f"--method must be one of {', '.join(METHODS)}; got {name!r}")
    method = METHODS[name]
    known = settings()
    unknown = sorted(k for k in overrides if k not in STAGES and k not in known)
    if unknown:
        raise PruneEvalError(f"unknown method setting(s) {', '.join(unknown)}; valid ones are "
                             f"{', '.join((*STAGES, *known))}")
    whole = {k: v for k, v in overrides.items() if k in STAGES}
    method = replace(method, **whole)
    for key, value in overrides.items():
        if key in STAGES:
            continue
        stage, setting = key.split(".")
        try:
            method = replace(method, **{stage: replace(getattr(method, stage), **{setting: value})})
        except (TypeError, ValueError) as exc:  # a value of another type than the setting's, met by its check
            raise PruneEvalError(f"method setting {key}={value!r} does not fit ({exc})") from exc
    # validated and typed as a stored one is: a setting given by its value ("analytic") becomes its enum
    return method_from_dict(asdict(method))


def _nested(flat: dict) -> dict:
    """A method as runs from before the stages stored it (one flat dict), in stages."""
    out: dict = {"name": flat.get("name")}
    for key, value in flat.items():
        if key == "contact":
            out["contact"] = value
        elif key in FLAT_SETTINGS:
            stage, setting = FLAT_SETTINGS[key].split(".")
            out.setdefault(stage, {})[setting] = value
    precheck = {"mode": PreCheckMode.NONE.value, "servo": False}
    if flat.get("precheck_approach") and flat.get("approach", True):
        precheck = {"mode": (PreCheckMode.EXACT if flat.get("precheck_exact") else PreCheckMode.SPHERES).value,
                    "servo": bool(flat.get("precheck_servo"))}
    out["precheck"] = precheck
    return out


def method_from_dict(data: dict) -> MethodConfig:
    """A method config as ``config.json`` stores it (enums as their values), rebuilt and type-checked;
    a run from before the stages (flat settings) or from before the contact rule (every touch a
    collision) is read as it ran."""
    import pydantic

    if "contact" not in data:
        data = {**data, "contact": {"rule": ContactRule.RIGID.value}}
    if not any(isinstance(data.get(stage), dict) for stage in ("poses", "cost", "precheck", "executor")):
        data = _nested(data)  # none of the stages that flat layout lacked: a run from before the stages
    try:
        return pydantic.TypeAdapter(MethodConfig).validate_python(data)
    except pydantic.ValidationError as exc:
        first = exc.errors()[0]
        raise PruneEvalError(f"method config: {'.'.join(map(str, first['loc']))}: {first['msg']}") from exc
    except PruneEvalError as exc:
        raise PruneEvalError(f"method config: {exc}") from exc
