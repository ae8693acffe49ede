"""Factory fixtures: small synthetic before/after pairs with known truth, in memory and on disk."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from prune_data.io import PointCloud, local_origin
from prune_data.synth.pairs import ScanPair, make_pair, write_pair

SMALL_DENSITY = 15000.0


def cloud_of(points_world: np.ndarray, name: str = "mem") -> PointCloud:
    """An in-memory PointCloud of world points."""
    origin = local_origin(points_world)
    return PointCloud(points_local=points_world - origin, origin=origin, path=Path(name))


def f1_removed(pred: np.ndarray, truth: np.ndarray) -> float:
    tp = int(((pred == 1) & (truth == 1)).sum())
    fp = int(((pred == 1) & (truth != 1)).sum())
    fn = int(((pred != 1) & (truth == 1)).sum())
    return 2 * tp / max(2 * tp + fp + fn, 1)


@pytest.fixture
def make_small_pair() -> Callable[..., ScanPair]:
    """Build a small pruned-tree scan pair (about 20k points per scan)."""

    def factory(seed: int = 0, **kwargs) -> ScanPair:
        kwargs.setdefault("density_per_m2", SMALL_DENSITY)
        return make_pair(seed, **kwargs)

    return factory


@pytest.fixture
def pair_files(tmp_path: Path, make_small_pair) -> Callable[..., dict[str, Path]]:
    """Write a small pair to ``tmp_path/<name>/`` as before.<fmt>, after.<fmt>, truth.npz."""

    def factory(seed: int = 0, fmt: str = "laz", name: str = "pair", **kwargs) -> dict[str, Path]:
        return write_pair(make_small_pair(seed, **kwargs), tmp_path / name, suffix=f".{fmt}")

    return factory
