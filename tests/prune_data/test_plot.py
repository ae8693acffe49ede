import numpy as np
import pytest

from prune_data.errors import ShapeError
from prune_data.plot import render_split


def test_render_split_draws_a_row_and_checks_its_arrays(tmp_path):
    import matplotlib.image as mpimg

    rng = np.random.default_rng(0)
    pts = rng.uniform([0, -0.5, 0], [6, 0.5, 3], (5000, 3))
    tree = (pts[:, 0] // 2).astype(np.int64)  # trees 0 (none), 1, 2
    wrong = pts[:, 0] % 2 > 1.9
    out = tmp_path / "row.png"
    render_split([("ours", pts, tree, wrong), ("peer", pts, tree[::-1].copy(), ~wrong)], out, title="a row")
    image = mpimg.imread(out)
    assert image.shape[0] > 300 and image.shape[1] > 1000
    # the wrong points are drawn in black: some pixels are black
    assert (image[..., :3].max(axis=-1) < 0.05).any()
    with pytest.raises(ShapeError):
        render_split([("bad", pts, tree[:10], wrong)], tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()
