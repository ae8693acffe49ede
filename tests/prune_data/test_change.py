import numpy as np
import pytest

from prune_data import change
from prune_data.change import ChangeConfig, ChangeMethod, detect_changes, distances_to
from prune_data.errors import ConfigError
from prune_data.visibility import RayScan, Sight, in_footprint, sight


def _cylinder(rng, start, end, radius, n):
    start, end = np.asarray(start, float), np.asarray(end, float)
    axis = end - start
    a = axis / np.linalg.norm(axis)
    u = np.cross(a, [0, 0, 1.0] if abs(a[2]) < 0.9 else [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    t = rng.uniform(0, 1, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    return start + t[:, None] * axis + radius * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)


def _two_scans(rng, kept, removed):
    """Before and after samplings, 1 mm noise, of a kept and a removed cylinder (start, end, radius, points)."""
    def sample():
        k, r = _cylinder(rng, *kept), _cylinder(rng, *removed)
        return k + rng.normal(0, 0.001, k.shape), r + rng.normal(0, 0.001, r.shape)
    return sample(), sample()


def _scene(seed):
    """A kept branch and a removed branch that starts 3.5 cm beside it and rises away; both scans sampled afresh."""
    rng = np.random.default_rng(seed)
    (kept_b, removed_b), (kept_a, _) = _two_scans(rng, ([0, 0, 0], [1.0, 0, 0], 0.01, 6000),
                                                  ([0.2, 0.035, 0], [1.0, 0.035, 0.25], 0.008, 4000))
    before = np.concatenate([kept_b, removed_b])
    truth = np.r_[np.zeros(len(kept_b), bool), np.ones(len(removed_b), bool)]
    return before, kept_a, truth


def test_radius_rule_is_the_papers_rule():
    before, after, _ = _scene(0)
    d = distances_to(before, after)
    result = detect_changes(before, d, ChangeConfig(method=ChangeMethod.RADIUS, radius_m=0.05))
    np.testing.assert_array_equal(result.removed, d > 0.05)


def test_region_recovers_removed_points_near_a_kept_branch():
    before, after, truth = _scene(1)
    d = distances_to(before, after)
    radius = detect_changes(before, d, ChangeConfig(method=ChangeMethod.RADIUS))
    region = detect_changes(before, d, ChangeConfig(), after=after)
    # its first quarter lies within 5 cm of the kept branch: the 5 cm rule misses it
    assert radius.removed[truth].mean() < 0.85
    assert region.removed[truth].mean() > 0.95
    assert region.removed[~truth].mean() < 0.01


def test_isolated_far_points_are_not_seeds():
    before, after, truth = _scene(2)
    rng = np.random.default_rng(0)
    noise = rng.uniform(-1, 2, (5, 3)) + [0, 0, 1.0]
    before = np.concatenate([before, noise])
    d = distances_to(before, after)
    result = detect_changes(before, d, ChangeConfig(), after=after)
    assert not result.removed[-5:].any()


def _lying_shoot_scene(seed):
    """A kept branch (2 cm radius) with a removed shoot lying along it 1.2 cm off its bark, and a strip
    of the kept bark, as wide as the shoot is long, that the after scan missed."""
    rng = np.random.default_rng(seed)
    (kept_b, shoot_b), (kept_a, _) = _two_scans(rng, ([0, 0, 0], [0.6, 0, 0], 0.02, 30000),
                                                ([0.1, 0.036, 0], [0.2, 0.036, 0.0], 0.004, 400))
    # the strip: the far side of the branch, 0.35-0.5 m along, 2.5 cm round the bark
    strip = lambda p: (p[:, 0] > 0.35) & (p[:, 0] < 0.5) & (p[:, 1] < -0.012)  # noqa: E731
    before = np.concatenate([kept_b, shoot_b])
    truth = np.r_[np.zeros(len(kept_b), bool), np.ones(len(shoot_b), bool)]
    return before, kept_a[~strip(kept_a)], truth, strip(before)


def test_a_whole_shoot_lying_along_kept_wood_is_removed_and_a_strip_of_bark_is_not():
    before, after, truth, strip = _lying_shoot_scene(3)
    d = distances_to(before, after)
    assert d[truth].max() < 0.025 and d[strip].max() > 0.008  # no seed on the shoot; the strip is a candidate
    without = detect_changes(before, d, ChangeConfig(shoots=False), after=after)
    assert without.removed[truth].mean() < 0.1
    result = detect_changes(before, d, ChangeConfig(), after=after)
    assert result.removed[truth].mean() > 0.9
    assert not result.removed[strip].any() and result.removed[~truth].mean() < 0.01


def test_distance_is_capped():
    d = distances_to(np.array([[0.0, 0, 0], [10.0, 0, 0]]), np.array([[0.0, 0, 0.01]]))
    np.testing.assert_allclose(d, [0.01, 1.0])


@pytest.mark.parametrize("kwargs", [{"radius_m": 0}, {"boundary_shift": 1.5}, {"connect_m": -1.0}, {"min_region_points": -1},
                                    {"shoot_round": 0}, {"shoot_spread_m": 0}, {"through_share": 1.0}, {"hidden_share": 0}])
def test_bad_change_config(kwargs):
    with pytest.raises(ConfigError):
        ChangeConfig(**kwargs)


def test_m3c2_labels_the_branch_the_after_scan_lacks(tmp_path, monkeypatch, capsys):
    # py4dgeo's M3C2 along each point's normal: the removed branch's cylinders hold no after point
    monkeypatch.chdir(tmp_path)
    before, after, truth = _scene(3)
    d = distances_to(before, after)
    result = detect_changes(before, d, ChangeConfig(method=ChangeMethod.M3C2), after=after)
    tp = (result.removed & truth).sum()
    assert tp / truth.sum() > 0.7 and tp / result.removed.sum() > 0.95
    with pytest.raises(ConfigError, match="needs the aligned after scan"):
        detect_changes(before, d, ChangeConfig(method=ChangeMethod.M3C2))
    # py4dgeo's own log file and INFO lines stay out of the working folder and stdout
    assert list(tmp_path.iterdir()) == [] and capsys.readouterr().out == ""


POSITIONS = np.array([[0.1, -2.5, 1.6], [0.5, -2.5, 1.4], [0.3, 2.5, 1.6]])
"""Two TLS positions in front of the test scenes (y < 0) and one behind."""


def _campaigns(before_meshes, after_meshes, seed):
    """Both campaigns of a scene, scanned by the simulator's TLS from :data:`POSITIONS` over the box
    around a branch along x at 1.5 m: the before and after hits, and the after scan as rays."""
    from prune_data.synth.sensors import Hits, Scene, TLSConfig, tls_scan

    rng = np.random.default_rng(seed)
    tls = TLSConfig(angular_step_deg=0.05, range_noise_m=0.001, intensity=False)
    lo, hi = np.array([-0.05, -0.1, 1.4]), np.array([0.65, 0.1, 1.6])

    def campaign(meshes):
        scene = Scene([(m, 0) for m in meshes])
        return Hits.concat([tls_scan(scene, p, lo, hi, tls, rng) for p in POSITIONS])

    before, after = campaign(before_meshes), campaign(after_meshes)
    return before, after, RayScan(after.points, after.source.astype(np.int64), POSITIONS)


def _branch():
    from prune_data.synth.mesh import rod_mesh

    return rod_mesh([0.0, 0, 1.5], [0.6, 0, 1.5], 0.02, sides=24)


def _scanned_pair(seed):
    """A kept branch (2 cm radius, along x) and a stubby removed shoot (2.5 cm long, 6 mm radius) lying
    1 cm off its front, scanned by the simulator's TLS from front and back. In the after campaign a
    post stands behind the branch (a neighbour's limb), hiding a stretch of its back from the back
    position; the front positions cannot see the back either."""
    from prune_data.synth.mesh import rod_mesh

    shoot = rod_mesh([0.28, -0.036, 1.5], [0.305, -0.036, 1.5], 0.006, sides=16)
    post = rod_mesh([0.45, 0.5, 1.3], [0.45, 0.5, 1.7], 0.08, sides=24)
    before, _, rays = _campaigns([_branch(), shoot], [_branch(), post], seed)
    return before.points, before.mesh == 1, rays


def test_the_after_scans_rays_find_a_lying_shoot_and_keep_bark_they_could_not_see():
    before, truth, rays = _scanned_pair(4)
    d = distances_to(before, rays.points)
    back = (before[:, 1] > 0.012) & ~truth
    # no seed on the shoot, which is too stubby for the whole-shoot rule; seeds on the branch's back
    assert d[truth].max() < 0.025 and d[back].max() > 0.025
    without = detect_changes(before, d, ChangeConfig(), after=rays.points)
    assert without.removed[truth].mean() < 0.1 and without.removed[back].mean() > 0.2
    result = detect_changes(before, d, ChangeConfig(), after=rays.points, rays=rays)
    assert result.removed[truth].mean() > 0.9
    assert result.removed[~truth].mean() < 0.01


def test_bark_whose_seeds_were_hidden_stays_kept_beside_weak_points_the_after_scan_looked_at():
    # the back stretch the post hid holds the seeds; beside it, on either side, the back position saw
    # the bark, and a loose layer of kept points 7 mm off it (as sparse fringes of real scans have)
    # is a weak candidate linked to the stretch that beams passed through. The seeds' occlusion
    # decides: counted over all the region's points, the seen fringe outvoted it
    before, truth, rays = _scanned_pair(4)
    d = distances_to(before, rays.points)
    back = (before[:, 1] > 0.012) & ~truth
    seeds = back & (d > 0.025)
    lo, hi = before[seeds, 0].min(), before[seeds, 0].max()
    beside = back & (d < 0.004) & (((before[:, 0] > hi) & (before[:, 0] < hi + 0.04))
                                   | ((before[:, 0] < lo) & (before[:, 0] > lo - 0.04)))
    out = before[beside] - np.c_[before[beside, 0], np.zeros(beside.sum()), np.full(beside.sum(), 1.5)]
    fringe = before[beside] + 0.007 * out / np.linalg.norm(out, axis=1)[:, None]
    cloud = np.concatenate([before, fringe])
    d = distances_to(cloud, rays.points)
    seen = (sight(fringe, rays, margin_m=0.005) == Sight.THROUGH).any(axis=1)
    assert seen.sum() > 0.1 * seeds.sum()
    result = detect_changes(cloud, d, ChangeConfig(), after=rays.points, rays=rays)
    assert not result.removed[:len(before)][seeds].any() and not result.removed[len(before):].any()


def test_a_removed_shoot_whose_seeds_were_hidden_is_removed_where_nothing_hid_its_other_points():
    # a shoot curls 3.6 cm from the branch's axis from its top round to its back, where the post of the
    # after campaign hides it from the back position and the branch from the front ones. Its seeds
    # (at the back, far from any after point) were all hidden; its top half, within 2.5 cm of the
    # bark, had nothing in front of it from any position: the after scan saw the space it filled
    from prune_data.synth.mesh import merge, rod_mesh

    angle = np.radians(np.linspace(90, -20, 12))
    path = np.column_stack([np.linspace(0.25, 0.5, 12), 0.036 * np.cos(angle), 1.5 + 0.036 * np.sin(angle)])
    shoot = merge([rod_mesh(path[i], path[i + 1], 0.005, sides=12) for i in range(len(path) - 1)])
    post = rod_mesh([0.45, 0.5, 1.3], [0.45, 0.5, 1.7], 0.08, sides=24)
    before, _, rays = _campaigns([_branch(), shoot], [_branch(), post], 4)
    truth = before.mesh == 1
    d = distances_to(before.points, rays.points)
    seeds = truth & (d > 0.025)
    codes = sight(before.points, rays, margin_m=0.006)
    hidden = ((codes == Sight.HIDDEN) | (codes == Sight.NONE)).all(axis=1) & (codes == Sight.HIDDEN).any(axis=1)
    nothing_in_front = ~(codes == Sight.HIDDEN).any(axis=1)
    assert seeds.sum() > 100 and hidden[seeds].all() and nothing_in_front[truth].mean() > 0.5
    result = detect_changes(before.points, d, ChangeConfig(), after=rays.points, rays=rays)
    assert result.removed[truth].mean() > 0.95 and not result.removed[~truth].any()


def test_a_shoot_with_nothing_behind_it_is_removed_where_the_after_beams_returned_nothing():
    # a stubby shoot 3.6 cm above a kept branch's axis, with the sky behind it from every position: no
    # after beam near it returned, so none passed "through" it, yet every position looked that way.
    # A strip of a tie (a flat plate) the after scan's beams fell beside is left clear alike, and stays
    from prune_data.synth.mesh import TriMesh, rod_mesh

    shoot = rod_mesh([0.28, 0, 1.536], [0.305, 0, 1.536], 0.006, sides=16)
    x0, x1, z0, z1 = 0.08, 0.13, 1.528, 1.543
    plate = TriMesh(np.array([[x0, 0.0, z0], [x1, 0.0, z0], [x1, 0.0, z1], [x0, 0.0, z1]]),
                    np.array([[0, 1, 2], [0, 2, 3]]), np.full(2, -1))
    before, after, rays = _campaigns([_branch(), shoot, plate], [_branch()], 5)
    on_shoot, on_plate = before.mesh == 1, before.mesh == 2
    d = distances_to(before.points, after.points)
    assert d[on_shoot | on_plate].max() < 0.025                    # no seed on either
    codes = sight(before.points[on_shoot], rays, margin_m=0.005)
    assert (codes == Sight.THROUGH).mean() < 0.1                   # the beams went on into the sky
    assert detect_changes(before.points, d, ChangeConfig(), after=after.points).removed[on_shoot].mean() < 0.1
    result = detect_changes(before.points, d, ChangeConfig(), after=after.points, rays=rays)
    assert result.removed[on_shoot].mean() > 0.9
    assert not result.removed[on_plate].any() and not result.removed[~on_shoot & ~on_plate].any()
    # outside the after file's footprint the same silence says nothing: the return may lie beyond its crop
    inside = in_footprint(before.points, rays)
    assert inside[on_shoot].all()
    near = after.points[:, 0] < 0.25
    cropped = RayScan(after.points[near], after.source[near].astype(np.int64), POSITIONS)
    assert not in_footprint(before.points[on_shoot], cropped).any()


def _brushing_shoot_scene(seed):
    """A kept branch along x (1 cm radius) and a removed shoot (4 mm) rising from its top, that passes
    between two kept branches (1.5 cm) touching its sides 5 cm up; and a short kept nub 35 cm along
    that the after scan missed. Returns before, after, the shoot's mask, its stub's (below the kept
    pair), the part of it between the pair and the nub's."""
    rng = np.random.default_rng(seed)
    noisy = lambda p: p + rng.normal(0, 0.0005, p.shape)  # noqa: E731
    kept = [([0, 0, 0], [0.6, 0, 0], 0.01, 20000),
            ([0, 0.019, 0.05], [0.2, 0.019, 0.05], 0.015, 12000), ([0, -0.019, 0.05], [0.2, -0.019, 0.05], 0.015, 12000)]
    kept_b = np.concatenate([noisy(_cylinder(rng, *k)) for k in kept])
    kept_a = np.concatenate([noisy(_cylinder(rng, *k)) for k in kept])
    shoot = noisy(_cylinder(rng, [0.1, 0, 0.008], [0.1, 0, 0.3], 0.004, 1500))
    nub = noisy(_cylinder(rng, [0.45, 0, 0.008], [0.45, 0, 0.027], 0.004, 100))
    before = np.concatenate([kept_b, shoot, nub])
    n_k, n_s = len(kept_b), len(shoot)
    is_shoot = np.r_[np.zeros(n_k, bool), np.ones(n_s, bool), np.zeros(len(nub), bool)]
    stub = is_shoot & (before[:, 2] > 0.016) & (before[:, 2] < 0.036)
    between = is_shoot & (before[:, 2] > 0.044) & (before[:, 2] < 0.056)
    is_nub = np.r_[np.zeros(n_k + n_s, bool), np.ones(len(nub), bool)]
    return before, kept_a, is_shoot, stub, between, is_nub


@pytest.mark.parametrize("seed", range(4))
def test_the_stub_of_a_shoot_beyond_where_it_brushed_kept_wood_is_removed_and_a_kept_nub_is_not(seed, monkeypatch):
    before, after, shoot, stub, between, nub = _brushing_shoot_scene(seed)
    d = distances_to(before, after)
    config = ChangeConfig(connect_m=0.012)
    # the stub lies beyond the weak threshold (5 mm) but holds no seed; the stretch between the kept
    # pair lies within it, and parts the stub from the rest of the shoot by more than one link
    assert np.median(d[stub]) > 0.008 and d[stub].max() < config.seed_m and d[between].max() < 0.005
    assert d[nub].max() > 0.012  # a candidate too, but with no removed region beside it
    result = detect_changes(before, d, config, after=after)
    assert result.removed[shoot & (before[:, 2] > 0.1)].all()
    assert result.removed[stub].mean() > 0.9
    assert not result.removed[nub].any()
    assert result.removed[~shoot].mean() < 0.001
    # it is this rule that takes the stub: no whole shoot, and beyond every other rule's reach
    monkeypatch.setattr(change, "SHOOT_REST_LINKS", 0.0)
    assert not detect_changes(before, d, config, after=after).removed[stub].any()


def test_a_shoot_stub_the_rays_found_hidden_stays_kept_beside_the_removed_shoot(monkeypatch):
    """The rest-of-a-shoot rule speaks for seedless regions only: a seeded region that the after
    scan's rays kept (its seeds hidden from every position) stays kept, however round and near."""
    before, after, shoot, stub, _, _ = _brushing_shoot_scene(0)
    d = distances_to(before, after)
    config = ChangeConfig(connect_m=0.012, seed_m=0.009)  # the stub's farthest points seed it

    def hidden_stub(points, seeds, comp, n_comp, rays, margin_m, config):
        # the verdict the rays give a region behind an occluder from every position: hidden
        on_stub = (np.abs(points[:, 0] - 0.1) < 0.006) & (points[:, 2] > 0.016) & (points[:, 2] < 0.036)
        hidden = np.zeros(n_comp, bool)
        hidden[np.unique(comp[on_stub])] = True
        return np.zeros(n_comp, bool), hidden

    monkeypatch.setattr(change, "_ray_verdicts", hidden_stub)
    rays = RayScan(after, np.zeros(len(after), np.int64), np.zeros((1, 3)))
    result = detect_changes(before, d, config, after=after, rays=rays)
    assert (d[stub] > config.seed_m).sum() >= config.min_region_points
    assert result.removed[shoot & (before[:, 2] > 0.1)].all()
    assert not result.removed[stub].any()
