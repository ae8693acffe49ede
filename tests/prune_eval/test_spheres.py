import numpy as np
from scipy.spatial import ConvexHull

from prune_eval.robot import FRAME_NAMES
from prune_eval.spheres import SAMPLE_SPACING_M, collision_pieces, load_spheres, piece_margin, spherize, surface_samples


def _depth(hull: ConvexHull, p: np.ndarray) -> np.ndarray:
    """Distance inside a convex hull (negative outside, a bound that is exact inside)."""
    return -(p @ hull.equations[:, :3].T + hull.equations[:, 3]).max(axis=1)


def test_shipped_spheres_cover_every_vertex_and_surface_of_every_piece():
    model = load_spheres()
    for frame, verts in collision_pieces():
        hull = ConvexHull(verts)
        pts = np.vstack([verts, surface_samples(hull, 0.004)])
        mine = model.frame == frame
        d = np.linalg.norm(pts[:, None] - model.center_link_m[mine][None], axis=-1) - model.radius_m[mine]
        assert (d.min(axis=1) <= 1e-9).all(), FRAME_NAMES[frame]


def test_shipped_spheres_stick_out_at_most_the_stated_bound():
    model = load_spheres()
    pieces = collision_pieces()
    for s in range(len(model.radius_m)):
        f = model.frame[s]
        bound = model.margin_m[FRAME_NAMES[f]]
        c = model.center_link_m[s]
        # a sphere whose radius is at most (depth of its centre + bound) in some piece of its frame
        # lies within the bound of that convex piece
        best = max(_depth(ConvexHull(v), c[None])[0] for fr, v in pieces if fr == f)
        assert model.radius_m[s] <= best + bound + 1e-6, (FRAME_NAMES[f], s)


def test_spherize_a_box():
    half = np.array([0.05, 0.02, 0.01])
    verts = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half
    margin = piece_margin(verts)
    assert margin == 0.01
    centers, radii = spherize(verts, margin_m=margin)
    hull = ConvexHull(verts)
    samples = surface_samples(hull, 0.002)
    covered = (np.linalg.norm(samples[:, None] - centers[None], axis=-1) <= radii).any(axis=1)
    assert covered.all()
    # points on the spheres lie within margin + spacing of the box
    rng = np.random.default_rng(0)
    u = rng.normal(size=(400, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    on = (centers[:, None] + radii[:, None, None] * u[None]).reshape(-1, 3)
    outside = np.linalg.norm(np.maximum(np.abs(on) - half, 0), axis=1)
    assert outside.max() <= margin + SAMPLE_SPACING_M + 1e-9


def test_self_collision_pairs_skip_neighbours():
    model = load_spheres()
    assert len(model.self_pairs) > 5
    assert (model.self_pairs[:, 1] - model.self_pairs[:, 0] >= 2).all()
