"""Path shortcutting and time parameterization within the Panda's velocity and acceleration limits.

Takes a collision-free piecewise-linear joint path; gives a shorter one (random shortcutting with
the same motion checks) and a timed trajectory: each segment a trapezoidal (or triangular)
velocity profile from rest to rest, with every joint scaled to the slowest one, so that no joint
exceeds its velocity or acceleration limit.

Usage::

    path = shortcut(checker, raw_path, attempts=200, seed=0)
    traj = time_parameterize(path, robot.qd_max_rad_s, QDD_MAX_RAD_S2, dt_s=0.01)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prune_eval.errors import PruneEvalError


@dataclass(frozen=True)
class Trajectory:
    """Samples of a timed joint trajectory: ``t_s`` (T,), ``q_rad`` (T, 7), ``qd_rad_s`` (T, 7)."""

    t_s: np.ndarray
    q_rad: np.ndarray
    qd_rad_s: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1]) if len(self.t_s) else 0.0


def shortcut(checker, path: np.ndarray, *, attempts: int = 200, seed: int = 0) -> np.ndarray:
    """Random shortcutting: join two random waypoints directly when the motion between them is free."""
    p = [np.asarray(q, dtype=np.float64) for q in path]
    rng = np.random.default_rng(seed)
    for _ in range(attempts):
        if len(p) < 3:
            break
        i, j = sorted(rng.choice(len(p), size=2, replace=False))
        if j - i < 2:
            continue
        if checker.valid_motion(p[i], p[j]):
            p = p[: i + 1] + p[j:]
    return np.array(p)


def _segment_limits(d: np.ndarray, v: np.ndarray, a: np.ndarray) -> tuple[float, float, float]:
    """Rate and acceleration limits of the path fraction s in [0, 1] along d, and the duration.

    Every joint moves by s * d_j, so s may change no faster than min_j v_j / |d_j| and accelerate
    no faster than min_j a_j / |d_j|; the rest-to-rest profile in s is a trapezoid (or a triangle).
    """
    moving = np.abs(d) > 1e-12
    if not moving.any():
        return 0.0, 0.0, 0.0
    vs = float(np.min(v[moving] / np.abs(d[moving])))
    as_ = float(np.min(a[moving] / np.abs(d[moving])))
    T = 1 / vs + vs / as_ if vs * vs / as_ <= 1 else 2 * np.sqrt(1 / as_)
    return vs, as_, float(T)


def _profile(tau: np.ndarray, T: float, vs: float, as_: float) -> tuple[np.ndarray, np.ndarray]:
    """s(t) and ds/dt of the rest-to-rest profile of duration T."""
    ta = min(vs / as_, T / 2)
    vp = as_ * ta
    s = np.where(tau < ta, 0.5 * as_ * tau ** 2,
                 np.where(tau < T - ta, 0.5 * as_ * ta ** 2 + vp * (tau - ta), 1 - 0.5 * as_ * (T - tau) ** 2))
    sd = np.where(tau < ta, as_ * tau, np.where(tau < T - ta, vp, as_ * (T - tau)))
    return s, sd


def time_parameterize(path: np.ndarray, qd_max_rad_s: np.ndarray, qdd_max_rad_s2: np.ndarray, *,
                      dt_s: float = 0.01, speed_fraction: float = 1.0) -> Trajectory:
    """Sample a rest-to-rest trapezoidal profile per segment at ``dt_s``.

    ``speed_fraction`` scales both limits (e.g. 0.5 to execute at half speed).
    """
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or len(path) < 1:
        raise PruneEvalError(f"a path must be (P, dof), got {path.shape}")
    if not 0 < speed_fraction <= 1:
        raise PruneEvalError(f"speed_fraction must be in (0, 1], got {speed_fraction}")
    v = np.asarray(qd_max_rad_s) * speed_fraction
    a = np.asarray(qdd_max_rad_s2) * speed_fraction
    ts, qs, qds = [np.zeros(1)], [path[:1]], [np.zeros((1, path.shape[1]))]
    t_end = 0.0
    for q0, q1 in zip(path[:-1], path[1:]):
        d = q1 - q0
        vs, as_, T = _segment_limits(d, v, a)
        if T <= 0:
            continue
        tau = np.append(np.arange(dt_s, T, dt_s), T)
        s, sd = _profile(tau, T, vs, as_)
        ts.append(t_end + tau)
        qs.append(q0 + s[:, None] * d)
        qds.append(sd[:, None] * d)
        t_end += T
    return Trajectory(np.concatenate(ts), np.vstack(qs), np.vstack(qds))
