"""The ``prune-data label`` pipeline: before/after scans to per-point pruning labels.

Takes two point clouds of one tree (before and after pruning, in any frames
within the expected re-scan misalignment) and gives per-point labels of the
before cloud (1 removed, 0 kept, 255 not tree), the distance of each before point
to the aligned after scan, the registration, counts and timings. Stages:
transform (optional) -> segment both (outlier removal on the before scan only) ->
register after onto before -> quality gate -> change detection against every
after point.

Usage::

    result = label_files("before.laz", "after.laz", "before.labels.laz", LabelConfig())
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from prune_data import __version__
from prune_data.change import ChangeConfig, ChangeMethod, detect_changes, distances_to
from prune_data.config import config_hash, config_to_dict, file_sha256
from prune_data.errors import ConfigError, InputError, RegistrationError
from prune_data.frames import apply_transform, load_transform, transform_points
from prune_data.io import TOF_SUFFIXES, PointCloud, json_text, labelled_las, read_cloud, with_scan_rays, write_las_to
from prune_data.outputs import Kind, atomic_path, check_file_output
from prune_data.register import RegisterConfig, RegistrationResult, register
from prune_data.segment import SegmentConfig, SegmentResult, segment_tree
from prune_data.visibility import RayScan

LABEL_KEPT, LABEL_REMOVED, LABEL_NOT_TREE = 0, 1, 255

Progress = Callable[[str], None]


@dataclass(frozen=True)
class LabelConfig:
    """Everything ``prune-data label`` does is fixed by this config and the input files."""

    segment: SegmentConfig = field(default_factory=SegmentConfig)
    register: RegisterConfig = field(default_factory=RegisterConfig)
    change: ChangeConfig = field(default_factory=ChangeConfig)
    force: bool = False
    seed: int = 0


@dataclass(frozen=True)
class LabelResult:
    """Outcome of :func:`label_pair`.

    Attributes
    ----------
    labels : (N,) uint8
        Per before point: 1 removed, 0 kept, 255 not tree.
    change_distance_m : (N,) float32
        Distance of each before point to the aligned after scan, capped at 1 m.
    T_before_after : (4, 4) float64
        Moves after points onto before points, in the before file's (world) frame.
    registration : RegistrationResult
        In the before cloud's local frame; ``registration_ok`` says whether it passed the gate.
    rays_positions : int
        The after scan's positions whose rays change detection used (0: the after file carries no
        rays, :func:`prune_data.io.with_scan_rays`).
    """

    labels: np.ndarray
    change_distance_m: np.ndarray
    T_before_after: np.ndarray
    registration: RegistrationResult
    registration_ok: bool
    segment_before: SegmentResult
    segment_after: SegmentResult
    thresholds: dict[str, float | None]
    timings_s: dict[str, float]
    rays_positions: int = 0

    @property
    def counts(self) -> dict[str, Any]:
        return {
            "points": int(self.labels.size),
            "tree": int((self.labels != LABEL_NOT_TREE).sum()),
            "removed": int((self.labels == LABEL_REMOVED).sum()),
            "kept": int((self.labels == LABEL_KEPT).sum()),
            "not_tree": int((self.labels == LABEL_NOT_TREE).sum()),
            "segmentation_before": dict(self.segment_before.removed),
            "segmentation_after": dict(self.segment_after.removed),
        }


def _local_to_world(T_local: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Express a transform between points relative to ``origin`` in the frame ``origin`` lives in."""
    T = T_local.copy()
    T[:3, 3] = T_local[:3, 3] + origin - T_local[:3, :3] @ origin
    return T


def label_pair(before: PointCloud, after: PointCloud, config: LabelConfig, *, progress: Progress | None = None) -> LabelResult:
    """Label the before cloud's points by change detection against the after cloud.

    Raises
    ------
    InputError
        Segmentation leaves no tree in one of the clouds.
    RegistrationError
        The clouds do not overlap, or the alignment fails the quality gate and
        ``config.force`` is false.
    """
    say = progress or (lambda stage: None)
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[name] = now - clock
        clock = now

    say("segmenting")
    seg_b = segment_tree(before.points_local, before.origin, config.segment, seed=config.seed)
    after_in_b = after.in_frame_of(before)
    # The after tree only feeds registration, whose robust kernel shrugs off outliers;
    # outlier removal there would double the costliest segmentation step for nothing.
    seg_a = segment_tree(after_in_b, before.origin, dataclasses.replace(config.segment, outlier_neighbors=0), seed=config.seed + 1)
    for cloud, seg in ((before, seg_b), (after, seg_a)):
        if seg.tree_mask.sum() < 10:
            removed = ", ".join(f"{k} {v}" for k, v in seg.removed.items())
            raise InputError(cloud.path, f"segmentation left {int(seg.tree_mask.sum())} tree points (removed: {removed})")
    lap("segment")

    say("registering")
    tree_b = before.points_local[seg_b.tree_mask]
    reg = register(tree_b, after_in_b[seg_a.tree_mask], config.register, seed=config.seed, before_all=before.points_local)
    problems = reg.problems(config.register)
    if problems and not config.force:
        raise RegistrationError(
            f"{after.path}: alignment onto {before.path.name} is poor ({'; '.join(problems)}); "
            "no labels written (pass --force to label anyway)"
        )
    lap("register")

    say("detecting changes")
    after_aligned = transform_points(after_in_b, reg.T_before_after)
    distance_m = distances_to(before.points_local, after_aligned)
    rays = None
    if after.scan_source is not None and config.change.uses_rays:
        known = after.scan_source >= 0
        positions = transform_points(after.scan_positions_local + (after.origin - before.origin), reg.T_before_after)
        rays = RayScan(after_aligned[known], after.scan_source[known], positions)
    change = detect_changes(tree_b, distance_m[seg_b.tree_mask], config.change, after=after_aligned, rays=rays,
                            seed=config.seed)
    labels = np.full(before.n_points, LABEL_NOT_TREE, dtype=np.uint8)
    labels[seg_b.tree_mask] = np.where(change.removed, LABEL_REMOVED, LABEL_KEPT)
    lap("change")

    return LabelResult(
        labels=labels,
        change_distance_m=distance_m.astype(np.float32),
        T_before_after=_local_to_world(reg.T_before_after, before.origin),
        registration=reg,
        registration_ok=not problems,
        segment_before=seg_b,
        segment_after=seg_a,
        thresholds={
            "radius_m": config.change.radius_m, "weak_m": change.weak_m,
            "connect_m": change.connect_m, "boundary_m": change.boundary_m,
        },
        rays_positions=0 if rays is None else len(rays.positions_m),
        timings_s=timings,
    )


def default_output(before_path: str | Path) -> Path:
    """``<before stem>.labels.laz`` beside the before file."""
    before_path = Path(before_path)
    return before_path.with_name(f"{before_path.stem}.labels.laz")


def sidecar_path(out_path: str | Path) -> Path:
    """The JSON written beside a labelled cloud: ``<out>.json``."""
    out_path = Path(out_path)
    return out_path.with_name(out_path.name + ".json")


def load_input(path: str | Path, *, transform: str | Path | None, intrinsics: str | Path | None) -> PointCloud:
    """Read a cloud and move it by the transform file, if one is given.

    Raises
    ------
    ConfigError
        A depth frame without a transform: its points are in the camera frame (z forward, y
        down), while segmentation (the ground below) and registration (yaw about z) need z up.
    """
    if Path(path).suffix.lower() in TOF_SUFFIXES and transform is None:
        raise ConfigError(f"{path}: a depth frame's points are in the camera frame (z forward, y down), and labelling "
                          "needs the world frame (z up); give --transform T_world_camera (--transform-after for the "
                          "after frame)")
    cloud = with_scan_rays(read_cloud(path, intrinsics=intrinsics))
    if transform is not None:
        cloud = apply_transform(cloud, load_transform(transform))
    return cloud


@dataclass(frozen=True)
class ScanPair:
    """Both scans of a pair as read, in the world frame, with the SHA-256 of each file taken at read time."""

    before: PointCloud
    after: PointCloud
    sha256: dict[str, str]


def check_distinct_files(before_path: str | Path, after_path: str | Path) -> dict[str, str]:
    """Refuse a pair whose after scan is the before file or a byte-identical copy; the files' SHA-256."""
    before_path, after_path = Path(before_path), Path(after_path)
    for p in (before_path, after_path):
        if not p.exists():
            raise InputError(p, "no such file")
        if not p.is_file():
            raise InputError(p, "is not a file")
    if os.path.samefile(before_path, after_path):
        raise InputError(after_path, f"is the same file as the before scan {before_path}; give the scan after pruning")
    sha = {"before": file_sha256(before_path), "after": file_sha256(after_path)}
    if sha["before"] == sha["after"]:
        raise InputError(after_path, f"is byte-identical to the before scan {before_path}; give the scan after pruning")
    return sha


def read_pair(
    before_path: str | Path, after_path: str | Path, *, transform: str | Path | None = None,
    transform_after: str | Path | None = None, intrinsics: str | Path | None = None,
    intrinsics_after: str | Path | None = None,
) -> ScanPair:
    """Both clouds, moved into the world frame (``transform_after`` and ``intrinsics_after``
    replace ``transform`` and ``intrinsics`` for the after cloud when given).

    Raises
    ------
    InputError
        The after scan is the before file, a byte-identical copy, or holds the same points.
    """
    sha = check_distinct_files(before_path, after_path)
    before = load_input(before_path, transform=transform, intrinsics=intrinsics)
    after = load_input(
        after_path,
        transform=transform_after if transform_after is not None else transform,
        intrinsics=intrinsics_after if intrinsics_after is not None else intrinsics,
    )
    if before.n_points == after.n_points and np.array_equal(before.points_world, after.points_world):
        raise InputError(after_path, f"holds the same points as the before scan {before_path}; give the scan after pruning")
    return ScanPair(before, after, sha)


BeforeRename = Callable[[LabelResult, ScanPair], None]


def label_files(
    before_path: str | Path,
    after_path: str | Path,
    out_path: str | Path | None,
    config: LabelConfig,
    *,
    transform: str | Path | None = None,
    transform_after: str | Path | None = None,
    intrinsics: str | Path | None = None,
    intrinsics_after: str | Path | None = None,
    overwrite: bool = False,
    progress: Progress | None = None,
    before_rename: BeforeRename | None = None,
    other_inputs: tuple[str | Path, ...] = (),
) -> tuple[LabelResult, Path]:
    """Read, label and write: the labelled LAZ at ``out_path`` and its JSON sidecar.

    ``transform`` moves both clouds into the world frame; ``transform_after``, when
    given, replaces it for the after cloud. The outputs are checked before any work (the
    ownership rule of :mod:`prune_data.outputs`: never an input, an existing one replaced
    only with ``overwrite`` and only if it is a labelled cloud this toolchain wrote) and
    written to temporaries; ``before_rename`` (a dataset commit) runs before they are
    renamed into place, so that nothing is left behind if it, or any stage, fails.
    ``other_inputs`` (a config file) are inputs the outputs must not alias either.
    """
    say = progress or (lambda stage: None)
    out = Path(out_path) if out_path is not None else default_output(before_path)
    inputs = [p for p in (before_path, after_path, transform, transform_after, intrinsics, intrinsics_after, *other_inputs)
              if p is not None]
    check_file_output(out, Kind.LABELLED_CLOUD, overwrite=overwrite, inputs=inputs)
    check_file_output(sidecar_path(out), Kind.LABEL_SIDECAR, overwrite=overwrite, inputs=inputs)
    t0 = time.perf_counter()
    say("reading")
    pair = read_pair(before_path, after_path, transform=transform, transform_after=transform_after,
                     intrinsics=intrinsics, intrinsics_after=intrinsics_after)
    before = pair.before
    t_read = time.perf_counter() - t0
    result = label_pair(before, pair.after, config, progress=progress)
    say("writing")
    t1 = time.perf_counter()
    with atomic_path(out, overwrite=overwrite) as tmp_cloud, atomic_path(sidecar_path(out), overwrite=overwrite) as tmp_json:
        write_las_to(tmp_cloud, labelled_las(before, result.labels, result.change_distance_m), compress=out.suffix.lower() == ".laz")
        timings = {"read": t_read, **result.timings_s, "write": time.perf_counter() - t1}
        timings["total"] = time.perf_counter() - t0
        result = dataclasses.replace(result, timings_s=timings)
        reg = result.registration
        tmp_json.write_text(json_text({
            "tool": "prune-data label",
            "version": __version__,
            "command": sys.argv,
            "inputs": {
                "before": {"path": str(before_path), "sha256": pair.sha256["before"]},
                "after": {"path": str(after_path), "sha256": pair.sha256["after"]},
                "transform": None if transform is None else str(transform),
                "transform_after": None if transform_after is None else str(transform_after),
            },
            "output": str(out),
            "config": config_to_dict(config),
            "config_sha256": config_hash(config),
            "T_before_after": result.T_before_after.tolist(),
            "origin": before.origin.tolist(),
            "registration": {
                "fitness": reg.fitness,
                "rmse_m": reg.rmse_m,
                "eval_distance_m": reg.eval_distance_m,
                "max_rmse_m": reg.max_rmse_m,
                "ok": result.registration_ok,
                "problems": reg.problems(config.register),
                "global_candidate": reg.chosen,
                "candidates": reg.candidates,
            },
            "change": {"method": ChangeMethod(config.change.method).value, **result.thresholds,
                       "after_scan_positions": result.rays_positions},
            "counts": result.counts,
            "timings_s": timings,
        }))
        if before_rename is not None:
            before_rename(result, pair)
    return result, out


__all__ = ["LabelConfig", "LabelResult", "label_pair", "label_files", "read_pair", "ScanPair", "default_output", "sidecar_path", "ChangeConfig", "RegisterConfig", "SegmentConfig"]
