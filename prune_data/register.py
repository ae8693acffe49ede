"""Registration of an after-pruning scan onto the before-pruning scan.

Takes the before and after tree points, both (N, 3) float64 in the before scan's
local frame, and gives the rigid transform ``T_before_after`` that moves after
points onto before points, with ICP fitness and inlier RMSE.

Global stage: candidate poses from an exhaustive yaw sweep over the expected
misalignment (trees stand upright, so yaw is the unknown that matters; tilt and
offset are left to ICP's basin) plus, optionally, an FPFH + RANSAC feature
match; each candidate is refined by a coarse point-to-plane ICP and the best by
fitness wins. Fine stage: point-to-plane ICP with a Tukey robust kernel on a
fine voxel grid, so that branches present in only one scan do not pull the fit.
The after scan is the ICP source because every after point should exist in the
before scan, not the other way round.

Usage::

    result = register(before_points, after_points, RegisterConfig(), seed=0)
    after_aligned = transform_points(after_points, result.T_before_after)
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from prune_data.config import enum_value
from prune_data.errors import ConfigError, RegistrationError
from prune_data.extras import require
from prune_data.geometry import check_shape, median_spacing


class IcpEngine(str, enum.Enum):
    """The ICP that refines each candidate and the chosen pose.

    ``open3d``: Open3D's point-to-plane ICP with a Tukey kernel. ``small_gicp``: small_gicp's
    point-to-plane ICP (no robust kernel: pairs farther than the correspondence distance are
    dropped), its own voxel grid, normals and kd-tree; extra ``icp``.
    """

    OPEN3D = "open3d"
    SMALL_GICP = "small_gicp"


@dataclass(frozen=True)
class RegisterConfig:
    """Parameters of :func:`register` (metres, degrees).

    Attributes
    ----------
    coarse_voxel_m, fine_voxel_m
        Voxel sizes of the global/coarse stage and of the fine ICP.
    max_yaw_deg, yaw_step_deg
        The yaw sweep covers [-max_yaw_deg, max_yaw_deg]; feature matches beyond it are
        rejected as implausible (a 2D fruiting wall looks alike turned by 180 degrees).
    max_tilt_deg
        Feature matches tilting the tree more than this are rejected.
    max_offset_m
        Before and after bounding boxes, grown by this, must intersect.
    use_features
        Add an FPFH + RANSAC candidate to the yaw sweep.
    icp
        The ICP of both stages (:class:`IcpEngine`).
    min_fitness, max_rmse_m, eval_distance_m
        Quality gate: share of after points within ``eval_distance_m`` of a before
        point after alignment, and the RMSE of those inliers. For sparse scans both
        distances grow with the before scan's median point spacing s (to at least 2 s
        and s), since a well-aligned point is then up to about s from its neighbour.
    """

    coarse_voxel_m: float = 0.04
    fine_voxel_m: float = 0.012
    max_yaw_deg: float = 45.0
    yaw_step_deg: float = 10.0
    max_tilt_deg: float = 10.0
    max_offset_m: float = 1.0
    use_features: bool = True
    min_fitness: float = 0.8
    max_rmse_m: float = 0.012
    eval_distance_m: float = 0.02
    icp: IcpEngine = IcpEngine.OPEN3D

    def __post_init__(self) -> None:
        object.__setattr__(self, "icp", enum_value(IcpEngine, self.icp, "icp"))
        for name in ("coarse_voxel_m", "fine_voxel_m", "yaw_step_deg", "eval_distance_m", "max_rmse_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if not 0 <= self.min_fitness <= 1:
            raise ConfigError(f"min_fitness must lie in [0, 1], got {self.min_fitness}")
        if not 0 <= self.max_yaw_deg <= 180:
            raise ConfigError(f"max_yaw_deg must lie in [0, 180], got {self.max_yaw_deg}")


@dataclass(frozen=True)
class RegistrationResult:
    """Outcome of :func:`register`.

    ``T_before_after`` (4, 4) float64 maps after points into the before frame (local
    frames of the inputs); ``fitness`` is the share of after points with a before point
    within ``eval_distance_m``; ``rmse_m`` the RMSE of those; ``max_rmse_m`` the RMSE
    the gate allows (both distances as used, after scaling to the point spacing);
    ``chosen`` names the winning global candidate.
    """

    T_before_after: np.ndarray
    fitness: float
    rmse_m: float
    eval_distance_m: float
    max_rmse_m: float
    candidates: int
    chosen: str

    def problems(self, config: RegisterConfig) -> list[str]:
        """Human-readable reasons why the alignment fails the quality gate (empty if it passes)."""
        out = []
        if self.fitness < config.min_fitness:
            out.append(f"fitness {self.fitness:.3f} < {config.min_fitness} within {self.eval_distance_m * 1000:.0f} mm")
        if not self.rmse_m <= self.max_rmse_m:
            out.append(f"inlier RMSE {self.rmse_m * 1000:.1f} mm > {self.max_rmse_m * 1000:.1f} mm")
        return out


def _pcd(points: np.ndarray, voxel_m: float, *, normals: bool = True):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(voxel_m)
    if normals:
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3.0 * voxel_m, max_nn=30))
    return pcd


def _icp(source, target, T_init: np.ndarray, max_dist_m: float, kernel_m: float, iterations: int) -> np.ndarray:
    import open3d as o3d

    reg = o3d.pipelines.registration
    estimation = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=kernel_m))
    result = reg.registration_icp(
        source, target, max_dist_m, T_init, estimation, reg.ICPConvergenceCriteria(max_iteration=iterations)
    )
    return np.asarray(result.transformation).copy()


class _Clouds:
    """One scan pair at one voxel size, prepared for the configured ICP engine."""

    def __init__(self, after: np.ndarray, before: np.ndarray, voxel_m: float, engine: IcpEngine) -> None:
        self.engine = engine
        self.src, self.tgt = _pcd(after, voxel_m), _pcd(before, voxel_m)  # Open3D's: candidates are scored on them
        if engine is IcpEngine.SMALL_GICP:
            require("icp", "icp: small_gicp")
            import small_gicp

            self._src, _ = small_gicp.preprocess_points(after, downsampling_resolution=voxel_m, num_neighbors=20)
            self._tgt, self._tree = small_gicp.preprocess_points(before, downsampling_resolution=voxel_m,
                                                                  num_neighbors=20)

    def icp(self, T_init: np.ndarray, max_dist_m: float, kernel_m: float, iterations: int) -> np.ndarray:
        if self.engine is IcpEngine.OPEN3D:
            return _icp(self.src, self.tgt, T_init, max_dist_m, kernel_m, iterations)
        import small_gicp

        result = small_gicp.align(self._tgt, self._src, self._tree, T_init, registration_type="PLANE_ICP",
                                  max_correspondence_distance=max_dist_m, max_iterations=iterations, num_threads=1)
        return np.asarray(result.T_target_source).copy()


def _yaw_candidates(before: np.ndarray, after: np.ndarray, config: RegisterConfig) -> list[tuple[str, np.ndarray]]:
    """Rotations about z through the after scan's median, translating medians onto each other."""
    c_before, c_after = np.median(before, axis=0), np.median(after, axis=0)
    n = int(np.floor(config.max_yaw_deg / config.yaw_step_deg))
    out = []
    for k in range(-n, n + 1):
        yaw = k * config.yaw_step_deg
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("z", yaw, degrees=True).as_matrix()
        T[:3, 3] = c_before - T[:3, :3] @ c_after
        out.append((f"yaw {yaw:+.0f} deg", T))
    return out


RANSAC_MAX_ITERATIONS = 100_000
RANSAC_BATCH = 256
RANSAC_CONFIDENCE = 0.999
EDGE_SIMILARITY = 0.9


def _kabsch(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Rigid transforms (B, 4, 4) that best move the point sets P (B, K, 3) onto Q (B, K, 3)."""
    cp, cq = P.mean(axis=1, keepdims=True), Q.mean(axis=1, keepdims=True)
    H = np.einsum("bki,bkj->bij", P - cp, Q - cq)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.transpose(0, 2, 1) @ U.transpose(0, 2, 1)))
    D = np.tile(np.eye(3), (len(P), 1, 1))
    D[:, 2, 2] = d
    R = Vt.transpose(0, 2, 1) @ D @ U.transpose(0, 2, 1)
    T = np.tile(np.eye(4), (len(P), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = cq[:, 0] - np.einsum("bij,bj->bi", R, cp[:, 0])
    return T


def _feature_candidate(source, target, config: RegisterConfig, seed: int) -> np.ndarray | None:
    """A pose from FPFH feature matches by RANSAC, deterministic for a seed.

    Open3D's FPFH features (each point's depends on its neighbours only) are matched mutually in
    feature space by a kd-tree; RANSAC then draws triplets of matches from a seeded numpy
    generator, keeps those whose edge lengths agree within 10 %, and scores each pose by the matches
    it brings within 1.5 coarse voxels. Open3D's own RANSAC shares its generator between threads,
    so its result changed from run to run with the thread schedule.
    """
    import open3d as o3d
    from scipy.spatial import cKDTree

    reg = o3d.pipelines.registration
    v = config.coarse_voxel_m
    param = o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * v, max_nn=100)
    f_src = np.asarray(reg.compute_fpfh_feature(source, param).data).T
    f_tgt = np.asarray(reg.compute_fpfh_feature(target, param).data).T
    p_src, p_tgt = np.asarray(source.points), np.asarray(target.points)
    _, to_tgt = cKDTree(f_tgt).query(f_src, k=1)
    _, back = cKDTree(f_src).query(f_tgt[to_tgt], k=1)
    mutual = np.flatnonzero(back == np.arange(len(f_src)))
    P, Q = p_src[mutual], p_tgt[to_tgt[mutual]]
    if len(P) < 3:
        return None
    rng = np.random.default_rng(seed)
    inlier_m = 1.5 * v
    best_count, best_T, tried, needed = 0, None, 0, RANSAC_MAX_ITERATIONS
    while tried < min(needed, RANSAC_MAX_ITERATIONS):
        idx = rng.integers(0, len(P), (RANSAC_BATCH, 3))
        tried += RANSAC_BATCH
        a, b = P[idx], Q[idx]
        ea = np.linalg.norm(a - np.roll(a, 1, axis=1), axis=2)
        eb = np.linalg.norm(b - np.roll(b, 1, axis=1), axis=2)
        ok = (np.minimum(ea, eb) >= EDGE_SIMILARITY * np.maximum(ea, eb)).all(axis=1) & (ea > 1e-9).all(axis=1)
        if not ok.any():
            continue
        T = _kabsch(a[ok], b[ok])
        moved = np.einsum("bij,nj->bni", T[:, :3, :3], P) + T[:, None, :3, 3]
        counts = (np.linalg.norm(moved - Q[None], axis=2) < inlier_m).sum(axis=1)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best_count, best_T = int(counts[k]), T[k]
            share = best_count / len(P)
            needed = int(np.ceil(np.log(1 - RANSAC_CONFIDENCE) / np.log(max(1 - share**3, 1e-12))))
    if best_T is None or best_count < 3:
        return None
    inliers = np.linalg.norm(P @ best_T[:3, :3].T + best_T[:3, 3] - Q, axis=1) < inlier_m
    T = _kabsch(P[inliers][None], Q[inliers][None])[0]
    yaw, pitch, roll = Rotation.from_matrix(T[:3, :3]).as_euler("zyx", degrees=True)
    if abs(yaw) > config.max_yaw_deg or max(abs(pitch), abs(roll)) > config.max_tilt_deg:
        return None
    return T


def check_overlap(before: np.ndarray, after: np.ndarray, max_offset_m: float) -> None:
    """Raise RegistrationError if the two clouds' boxes, grown by ``max_offset_m``, do not meet."""
    lo_b, hi_b = before.min(axis=0) - max_offset_m, before.max(axis=0) + max_offset_m
    lo_a, hi_a = after.min(axis=0), after.max(axis=0)
    gap = np.maximum(np.maximum(lo_a - hi_b, lo_b - hi_a), 0.0)
    if (gap > 0).any():
        raise RegistrationError(
            f"before and after scans do not overlap: their bounding boxes are {np.linalg.norm(gap) + max_offset_m:.2f} m apart "
            f"(more than the {max_offset_m} m a re-scan may move)"
        )


def register(
    before: np.ndarray, after: np.ndarray, config: RegisterConfig, *, seed: int, before_all: np.ndarray | None = None
) -> RegistrationResult:
    """Align ``after`` onto ``before``; both (N, 3) float64 in the same local frame. See the module docstring.

    ``before_all``, the whole before scan, is what the quality gate measures the aligned
    after points against (default ``before``), so that an object the two segmentations
    treated differently (a pole joined to one tree but not the other) does not count as
    misalignment.
    """
    import open3d as o3d

    check_shape(before, (None, 3), "before points")
    check_shape(after, (None, 3), "after points")
    check_overlap(before, after, config.max_offset_m)
    reg = o3d.pipelines.registration
    v = config.coarse_voxel_m
    coarse = _Clouds(after, before, v, config.icp)
    src_c, tgt_c = coarse.src, coarse.tgt
    if len(src_c.points) < 10 or len(tgt_c.points) < 10:
        raise RegistrationError("too few points to register before and after (fewer than 10 voxels)")

    candidates = _yaw_candidates(before, after, config)
    if config.use_features:
        T_feat = _feature_candidate(src_c, tgt_c, config, seed)
        if T_feat is not None:
            candidates.append(("fpfh+ransac", T_feat))

    scored = []
    for name, T0 in candidates:
        T = coarse.icp(T0, max_dist_m=5.0 * v, kernel_m=2.0 * v, iterations=20)
        T = coarse.icp(T, max_dist_m=2.0 * v, kernel_m=v, iterations=20)
        ev = reg.evaluate_registration(src_c, tgt_c, v, T)
        scored.append((ev.fitness, -ev.inlier_rmse, name, T))
    scored.sort(key=lambda s: (s[0], s[1]), reverse=True)
    _, _, chosen, T = scored[0]

    fv = config.fine_voxel_m
    fine = _Clouds(after, before, fv, config.icp)
    src_f, tgt_f = fine.src, fine.tgt
    T = fine.icp(T, max_dist_m=4.0 * fv, kernel_m=2.0 * fv, iterations=30)
    T = fine.icp(T, max_dist_m=1.5 * fv, kernel_m=fv, iterations=30)
    spacing_m = median_spacing(before, seed=seed)
    eval_m = max(config.eval_distance_m, 2.0 * spacing_m)
    gate_target = tgt_f if before_all is None else _pcd(before_all, fv, normals=False)
    ev = reg.evaluate_registration(src_f, gate_target, eval_m, T)
    return RegistrationResult(
        T_before_after=T,
        fitness=float(ev.fitness),
        rmse_m=float(ev.inlier_rmse) if ev.fitness > 0 else float("inf"),
        eval_distance_m=eval_m,
        max_rmse_m=max(config.max_rmse_m, spacing_m),
        candidates=len(candidates),
        chosen=chosen,
    )
