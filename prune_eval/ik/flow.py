"""IKFlow, our own: a conditional normalizing flow over the Panda's 7 joint angles given the TCP pose.

Takes TCP poses in the robot's base frame; gives joint configurations drawn from the flow, many per
pose, spread over the pose's self-motion. The flow is a stack of Glow/RealNVP affine coupling
layers (each conditioned on the pose and on IKFlow's softflow noise scale) separated by fixed
permutations, so that both density evaluation and sampling are one pass of parallel MLPs.
Trained by maximum likelihood on forward-kinematics samples drawn uniformly within the joint
limits.

Usage::

    flow = load_flow()                                   # the shipped weights
    q_rad = flow.sample(T_base_tcp, n=1000, seed=0)      # (1000, 7)
    python -m prune_eval.ik.flow                         # see ``prune-eval train-ik``
"""

from __future__ import annotations

import copy
import enum
import functools
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from prune_eval.errors import PruneEvalError
from prune_eval.robot import Robot, load_robot
from prune_eval.shipped import WEIGHTS_PATH



@dataclass(frozen=True)
class FlowConfig:
    """Architecture and training of the flow (``prune-eval train-ik``).

    The defaults are sized for this project's 2-core CPUs: IKFlow's Panda model has 12 couplings
    of 1024 units; these are smaller so that training fits an hour and sampling 1,000
    configurations takes milliseconds on one core.
    """

    couplings: int = 8
    hidden: int = 160
    layers: int = 3
    scale_clamp: float = 2.0
    softflow_max: float = 0.002
    batch: int = 1024
    steps: int = 24000
    lr: float = 5e-4
    lr_final_fraction: float = 0.05
    minutes: float = 55.0
    seed: int = 0
    threads: int = 0


class Precision(enum.Enum):
    """Arithmetic of the flow's MLPs when sampling (training is always float32).

    ``AUTO`` is ``BFLOAT16`` on CPUs that multiply bfloat16 natively (AMX or AVX512-BF16), where it
    samples about 1.8 times faster with the same yield of refined solutions (docs/ik.md), and
    ``FLOAT32`` elsewhere, where bfloat16 is emulated and slower.
    """

    AUTO = "auto"
    FLOAT32 = "float32"
    BFLOAT16 = "bfloat16"

    def resolved(self) -> Precision:
        """The arithmetic this precision means on this CPU (``AUTO`` decided)."""
        if self is Precision.AUTO:
            return Precision.BFLOAT16 if native_bfloat16() else Precision.FLOAT32
        return self


@functools.cache
def native_bfloat16() -> bool:
    """Whether this CPU multiplies bfloat16 matrices in hardware (AMX tiles or AVX512-BF16)."""
    import torch

    checks = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(getattr(torch.cpu, name, lambda: False)() for name in checks)


def pose_features(T_base_tcp: np.ndarray) -> np.ndarray:
    """(N, 9) condition: TCP position (m) and the first two columns of its rotation (continuous)."""
    T = np.asarray(T_base_tcp, dtype=np.float64).reshape(-1, 4, 4)
    return np.concatenate([T[:, :3, 3], T[:, :3, 0], T[:, :3, 1]], axis=1)


def _build(config: FlowConfig, dim: int, cond_dim: int):
    import torch
    from torch import nn

    class Coupling(nn.Module):
        def __init__(self, perm: torch.Tensor) -> None:
            super().__init__()
            self.register_buffer("perm", perm)
            self.register_buffer("inv", torch.argsort(perm))
            self.n_a = dim // 2
            width = [self.n_a + cond_dim] + [config.hidden] * config.layers
            mods: list[nn.Module] = []
            for a, b in zip(width[:-1], width[1:]):
                mods += [nn.Linear(a, b), nn.SiLU()]
            last = nn.Linear(config.hidden, 2 * (dim - self.n_a))
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)
            self.net = nn.Sequential(*mods, last)

        def _st(self, xa, cond, net=None):
            h = torch.cat([xa, cond], dim=1)
            if net is None:
                h = self.net(h)
            else:
                # the MLP's bfloat16 copy; the coupling's affine map stays in float32
                h = net(h.bfloat16()).float()
            s, t = h.chunk(2, dim=1)
            s = config.scale_clamp * torch.tanh(s / config.scale_clamp)
            return s, t

        def forward(self, x, cond):
            x = x[:, self.perm]
            xa, xb = x[:, :self.n_a], x[:, self.n_a:]
            s, t = self._st(xa, cond)
            return torch.cat([xa, xb * torch.exp(s) + t], dim=1), s.sum(1)

        def inverse(self, y, cond, net=None):
            ya, yb = y[:, :self.n_a], y[:, self.n_a:]
            s, t = self._st(ya, cond, net)
            x = torch.cat([ya, (yb - t) * torch.exp(-s)], dim=1)
            return x[:, self.inv]

    class Flow(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            g = torch.Generator().manual_seed(config.seed)
            self.blocks = nn.ModuleList([Coupling(torch.randperm(dim, generator=g)) for _ in range(config.couplings)])

        def log_prob(self, x, cond):
            logdet = torch.zeros(x.shape[0], dtype=x.dtype)
            for b in self.blocks:
                x, ld = b(x, cond)
                logdet = logdet + ld
            return -0.5 * (x ** 2).sum(1) - 0.5 * dim * np.log(2 * np.pi) + logdet

        def inverse(self, z, cond, nets=None):
            for k in reversed(range(len(self.blocks))):
                z = self.blocks[k].inverse(z, cond, None if nets is None else nets[k])
            return z

    return Flow()


class IKFlow:
    """A trained flow with its joint normalization; ``sample`` gives configurations for poses."""

    def __init__(self, config: FlowConfig, state: dict | None = None, *, robot: Robot | None = None,
                 card: dict | None = None) -> None:
        import torch

        self.config = config
        self.robot = robot or load_robot()
        self.card = card or {}
        self.model = _build(config, self.robot.dof, 10)
        if state is not None:
            self.model.load_state_dict(state)
        self.model.eval()
        self._bf16_nets = None
        self._lo = torch.tensor(self.robot.q_lower_rad, dtype=torch.float32)
        self._span = torch.tensor(self.robot.q_upper_rad - self.robot.q_lower_rad, dtype=torch.float32)

    def _normalize(self, q):
        return 2 * (q - self._lo) / self._span - 1

    def _denormalize(self, x):
        return (x + 1) / 2 * self._span + self._lo

    def _nets(self, precision: Precision):
        """The MLPs to sample with: None for the float32 model itself, else bfloat16 copies."""
        import torch

        if precision.resolved() is Precision.FLOAT32:
            return None
        if self._bf16_nets is None:
            self._bf16_nets = [copy.deepcopy(b.net).to(torch.bfloat16) for b in self.model.blocks]
        return self._bf16_nets

    def sample(self, T_base_tcp: np.ndarray, n: int, *, seed: int = 0, latent_std: float = 1.0,
               precision: Precision = Precision.FLOAT32) -> np.ndarray:
        """(n, 7) joint configurations for one TCP pose, or (P, n, 7) for P poses.

        ``latent_std`` < 1 trades diversity for accuracy (IKFlow's latent scaling). ``precision``
        is the MLPs' arithmetic; the draws are refined afterwards, so bfloat16's rounding (about
        0.01 of the normalized joint range) costs no solutions.
        """
        import torch

        T = np.asarray(T_base_tcp, dtype=np.float64)
        single = T.shape == (4, 4)
        feats = pose_features(T)
        P = len(feats)
        g = torch.Generator().manual_seed(int(seed))
        with torch.inference_mode():
            cond = torch.tensor(feats, dtype=torch.float32).repeat_interleave(n, dim=0)
            cond = torch.cat([cond, torch.zeros(len(cond), 1)], dim=1)
            z = torch.randn(len(cond), self.robot.dof, generator=g) * latent_std
            q = self._denormalize(self.model.inverse(z, cond, self._nets(precision))).double().numpy()
        q = q.reshape(P, n, self.robot.dof)
        return q[0] if single else q

    def nll(self, q_rad: np.ndarray, T_base_tcp: np.ndarray) -> float:
        """Mean negative log-likelihood (normalized joint space) of configurations under their poses."""
        import torch

        with torch.inference_mode():
            x = self._normalize(torch.tensor(q_rad, dtype=torch.float32))
            cond = torch.cat([torch.tensor(pose_features(T_base_tcp), dtype=torch.float32),
                              torch.zeros(len(x), 1)], dim=1)
            return float(-self.model.log_prob(x, cond).mean())

    def save(self, path: Path) -> None:
        import torch

        from prune_data.outputs import atomic_path

        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path, overwrite=True) as tmp:
            torch.save({"config": asdict(self.config), "state": self.model.state_dict(), "card": self.card}, tmp)


def load_flow(path: Path = WEIGHTS_PATH) -> IKFlow:
    """The flow stored at ``path`` (the shipped weights by default), loaded with weights_only."""
    import torch

    if not Path(path).is_file():
        raise PruneEvalError(f"{path}: no IK flow weights; train them with `prune-eval train-ik`")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
        return IKFlow(FlowConfig(**blob["config"]), blob["state"], card=blob.get("card", {}))
    except Exception as exc:  # noqa: BLE001 - torch raises many types on a file that is not ours
        raise PruneEvalError(f"{path}: not IK flow weights of prune-eval ({type(exc).__name__}: "
                             f"{' '.join(str(exc).split())[:200]})") from exc


def train_flow(config: FlowConfig, *, progress: Callable[[int, float, float], None] | None = None,
               log_path: Path | None = None, init: IKFlow | None = None) -> IKFlow:
    """Train a flow by maximum likelihood on uniform joint samples and their FK.

    From scratch, or, with ``init``, on from a trained flow of the same architecture (its card goes
    into the new card's ``continued_from``, so the weights' whole history stays on record).

    Stops after ``config.steps`` steps or ``config.minutes`` minutes, whichever comes first; the
    learning rate follows a cosine from ``lr`` to ``lr * lr_final_fraction`` over the steps.
    ``progress(step, loss, elapsed_s)`` is called every 50 steps and at the last; the loss log goes to
    ``log_path`` as JSON lines.
    """
    import torch

    if config.threads:
        torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    robot = load_robot()
    if init is not None:
        shape = ("couplings", "hidden", "layers")
        if any(getattr(init.config, k) != getattr(config, k) for k in shape):
            raise PruneEvalError("a continued training must keep the flow's couplings, hidden units and layers: "
                                 + ", ".join(f"{k}={getattr(init.config, k)}" for k in shape))
    flow = IKFlow(config, init.model.state_dict() if init is not None else None, robot=robot)
    model = flow.model
    model.train()
    device = "cuda" if torch.cuda.is_available() else "cpu"
    model.to(device)
    lo, span = flow._lo.to(device), flow._span.to(device)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.steps, eta_min=config.lr * config.lr_final_fraction)
    rng = np.random.default_rng(config.seed)
    t0 = time.perf_counter()
    log = open(log_path, "w") if log_path else None
    step, loss_avg = 0, float("nan")
    try:
        for step in range(1, config.steps + 1):
            q = robot.sample(config.batch, rng)
            feats = pose_features(robot.tcp_pose(q))
            x = 2 * (torch.tensor(q, dtype=torch.float32, device=device) - lo) / span - 1
            c = torch.rand(config.batch, 1, device=device) * config.softflow_max
            x = x + c * torch.randn_like(x)
            cond = torch.cat([torch.tensor(feats, dtype=torch.float32, device=device), c], dim=1)
            loss = -model.log_prob(x, cond).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            opt.step()
            sched.step()
            value = float(loss.detach())
            loss_avg = value if step == 1 else 0.98 * loss_avg + 0.02 * value
            elapsed = time.perf_counter() - t0
            if step % 50 == 0 or step == 1 or step == config.steps:
                if log:
                    log.write(json.dumps({"step": step, "loss": round(value, 4), "loss_avg": round(loss_avg, 4),
                                          "lr": sched.get_last_lr()[0], "elapsed_s": round(elapsed, 1)}) + "\n")
                    log.flush()
                if progress:
                    progress(step, loss_avg, elapsed)
            if elapsed > config.minutes * 60:
                break
    finally:
        if log:
            log.close()
    model.to("cpu").eval()
    flow.card = {"steps": step, "batch": config.batch, "samples_seen": step * config.batch,
                 "train_minutes": round((time.perf_counter() - t0) / 60, 1), "final_loss": round(loss_avg, 4),
                 "device": device, "torch": str(torch.__version__)}
    if init is not None:
        flow.card["continued_from"] = init.card
    return flow
