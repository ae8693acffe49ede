"""Simulated sensors: a terrestrial laser scanner (RIEGL VZ-400-like) and a ToF camera
(Azure Kinect NFOV unbinned), both by ray casting against triangle meshes.

Takes a :class:`Scene` (meshes, each with a part id) and sensor poses, and gives points
with the part and triangle each one came from, so that every point has its truth.

Usage::

    scene = Scene([(tree_mesh, PART_TREE), (ground, PART_GROUND)])
    hits = tls_scan(scene, scanner_xyz, aabb_lo, aabb_hi, TLSConfig(), rng)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prune_data.io import Intrinsics
from prune_data.synth.mesh import TriMesh

PARTS = ("tree", "ground", "pole", "wire", "drip_line", "neighbour", "flying_pixel")
PART_TREE, PART_GROUND, PART_POLE, PART_WIRE, PART_DRIP, PART_NEIGHBOUR, PART_FLYING = range(len(PARTS))
REFLECTANCE = np.array([0.45, 0.25, 0.6, 0.8, 0.3, 0.45, 0.3])


@dataclass(frozen=True)
class TLSConfig:
    """Terrestrial laser scanner: angular step (deg), range noise (m), intensity on/off."""

    angular_step_deg: float = 0.1
    range_noise_m: float = 0.003
    intensity: bool = True


@dataclass(frozen=True)
class ToFConfig:
    """Azure Kinect NFOV unbinned: 640 x 576 px, 75 x 65 deg, 0.5-3.86 m; noise 1 mm + 1.5 mm/m^2."""

    width: int = 640
    height: int = 576
    fov_h_deg: float = 75.0
    fov_v_deg: float = 65.0
    min_range_m: float = 0.5
    max_range_m: float = 3.86
    noise_base_m: float = 0.001
    noise_per_m2: float = 0.0015
    flying_jump_m: float = 0.05
    flying_chance: float = 0.3

    def intrinsics(self) -> Intrinsics:
        fx = 0.5 * self.width / np.tan(np.radians(0.5 * self.fov_h_deg))
        fy = 0.5 * self.height / np.tan(np.radians(0.5 * self.fov_v_deg))
        return Intrinsics(fx=fx, fy=fy, cx=0.5 * self.width - 0.5, cy=0.5 * self.height - 0.5,
                          width=self.width, height=self.height, depth_scale=1000.0)


@dataclass(frozen=True)
class Hits:
    """Ray hits: ``points`` (N, 3) float64, ``part`` (N,) uint8, ``mesh`` (N,) index into the
    scene's meshes, ``triangle`` (N,) triangle index within that mesh, ``intensity`` (N,) uint16 or None,
    ``source`` (N,) uint16 (which scan position of a campaign made the hit, 0-based) or None."""

    points: np.ndarray
    part: np.ndarray
    mesh: np.ndarray
    triangle: np.ndarray
    intensity: np.ndarray | None = None
    source: np.ndarray | None = None

    @staticmethod
    def concat(items: list["Hits"]) -> "Hits":
        """The hits of several scans in turn; ``source`` numbers the scans 0, 1, ... in the list's order."""
        return Hits(
            np.concatenate([h.points for h in items]), np.concatenate([h.part for h in items]),
            np.concatenate([h.mesh for h in items]), np.concatenate([h.triangle for h in items]),
            None if any(h.intensity is None for h in items) else np.concatenate([h.intensity for h in items]),
            np.concatenate([np.full(len(h.points), k, dtype=np.uint16) for k, h in enumerate(items)]),
        )

    def select(self, mask: np.ndarray) -> "Hits":
        """The hits where ``mask`` (N,) bool is true."""
        return Hits(self.points[mask], self.part[mask], self.mesh[mask], self.triangle[mask],
                    None if self.intensity is None else self.intensity[mask],
                    None if self.source is None else self.source[mask])


class Scene:
    """An open3d RaycastingScene over meshes that each carry a part id."""

    def __init__(self, meshes: list[tuple[TriMesh, int]]) -> None:
        import open3d as o3d

        self._scene = o3d.t.geometry.RaycastingScene()
        self.parts = np.array([p for _, p in meshes], dtype=np.uint8)
        ids = []
        for mesh, _ in meshes:
            ids.append(self._scene.add_triangles(
                o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.triangles.astype(np.uint32))))
        self._mesh_of_id = np.zeros(max(ids) + 1, dtype=np.int64)
        self._mesh_of_id[ids] = np.arange(len(ids))

    def cast(self, origins: np.ndarray, directions: np.ndarray, *, chunk: int = 2_000_000):
        """Cast rays from ``origins`` ((3,) or (N, 3)) along ``directions`` (N, 3).

        Returns, for the rays that hit: their indices, t (in units of |direction|), mesh
        index, triangle index and the triangle normal.
        """
        import open3d as o3d

        origins = np.broadcast_to(np.asarray(origins, float), directions.shape)
        out: list[tuple] = []
        for s in range(0, len(directions), chunk):
            rays = np.concatenate([origins[s:s + chunk], directions[s:s + chunk]], axis=1).astype(np.float32)
            ans = self._scene.cast_rays(o3d.core.Tensor(rays))
            t = ans["t_hit"].numpy()
            hit = np.isfinite(t)
            out.append((
                np.flatnonzero(hit) + s, t[hit].astype(np.float64),
                self._mesh_of_id[ans["geometry_ids"].numpy()[hit]],
                ans["primitive_ids"].numpy()[hit].astype(np.int64),
                ans["primitive_normals"].numpy()[hit].astype(np.float64),
            ))
        return tuple(np.concatenate([o[k] for o in out]) for k in range(5))


def _angles(lo: np.ndarray, hi: np.ndarray, at: np.ndarray) -> tuple[float, float, float, float]:
    """The azimuth and elevation window (radians) that holds every direction from ``at`` into the box
    ``lo``..``hi``. Azimuth bounds lie at the box's corners seen from outside it in x and y (all round
    from inside); the steepest elevations lie where the box's top and bottom come nearest in x and y,
    which is a corner only when the scanner stands beside no side of the box."""
    corners = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]) - at[:2]
    centre_az = np.arctan2(*(0.5 * (lo + hi) - at)[[1, 0]])
    near_xy = float(np.linalg.norm(np.clip(at[:2], lo[:2], hi[:2]) - at[:2]))
    far_xy = float(np.linalg.norm(corners, axis=1).max())
    if near_xy == 0.0:
        az_lo, az_hi = centre_az - np.pi, centre_az + np.pi
    else:
        az = np.angle(np.exp(1j * (np.arctan2(corners[:, 1], corners[:, 0]) - centre_az))) + centre_az
        az_lo, az_hi = float(az.min()), float(az.max())
    up, down = float(hi[2] - at[2]), float(lo[2] - at[2])
    el_hi = np.arctan2(up, near_xy if up > 0 else far_xy)
    el_lo = np.arctan2(down, near_xy if down < 0 else far_xy)
    return az_lo, az_hi, float(el_lo), float(el_hi)


def tls_scan(scene: Scene, scanner_xyz: np.ndarray, lo: np.ndarray, hi: np.ndarray, config: TLSConfig, rng: np.random.Generator) -> Hits:
    """Scan the box ``lo``..``hi`` from ``scanner_xyz`` on a regular azimuth/elevation grid."""
    scanner_xyz = np.asarray(scanner_xyz, float)
    az0, az1, el0, el1 = _angles(np.asarray(lo, float), np.asarray(hi, float), scanner_xyz)
    step = np.radians(config.angular_step_deg)
    az, el = np.meshgrid(np.arange(az0, az1, step), np.arange(el0, el1, step), indexing="ij")
    d = np.column_stack([(np.cos(el) * np.cos(az)).ravel(), (np.cos(el) * np.sin(az)).ravel(), np.sin(el).ravel()])
    idx, t, mesh, tri, normal = scene.cast(scanner_xyz, d)
    dirs = d[idx]
    points = scanner_xyz + (t + rng.normal(0, config.range_noise_m, t.shape))[:, None] * dirs
    intensity = None
    if config.intensity:
        cos_inc = np.abs((normal * dirs).sum(axis=1))
        raw = REFLECTANCE[scene.parts[mesh]] * cos_inc / (1.0 + (t / 20.0) ** 2)
        intensity = np.clip(raw * 60000 * rng.lognormal(0, 0.1, raw.shape), 0, 65535).astype(np.uint16)
    return Hits(points, scene.parts[mesh], mesh, tri, intensity)


def tof_frame(scene: Scene, T_world_camera: np.ndarray, config: ToFConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One depth frame from a camera at ``T_world_camera`` (camera x right, y down, z forward).

    Returns the depth image (H, W) uint16 in millimetres (0 = no return), and per pixel the
    part (uint8), mesh index and triangle index of what it saw (-1 where nothing).
    Range noise grows with the square of the distance; at depth edges a share of the
    pixels become flying pixels between the two surfaces (part ``flying_pixel``).
    """
    intr = config.intrinsics()
    v, u = np.mgrid[0:config.height, 0:config.width]
    d_cam = np.column_stack([((u - intr.cx) / intr.fx).ravel(), ((v - intr.cy) / intr.fy).ravel(), np.ones(u.size)])
    R, o = T_world_camera[:3, :3], T_world_camera[:3, 3]
    idx, z, mesh, tri, _ = scene.cast(o, d_cam @ R.T)
    depth = np.zeros(u.size)
    part = np.full(u.size, 255, dtype=np.uint8)
    mesh_px = np.full(u.size, -1, dtype=np.int64)
    tri_px = np.full(u.size, -1, dtype=np.int64)
    ok = (z >= config.min_range_m) & (z <= config.max_range_m)
    idx, z, mesh, tri = idx[ok], z[ok], mesh[ok], tri[ok]
    depth[idx] = z + rng.normal(0, 1, z.shape) * (config.noise_base_m + config.noise_per_m2 * z**2)
    part[idx], mesh_px[idx], tri_px[idx] = scene.parts[mesh], mesh, tri
    img = depth.reshape(config.height, config.width)
    from scipy.ndimage import maximum_filter, minimum_filter

    big = np.where(img > 0, img, np.inf)
    lo, hi = minimum_filter(big, size=3), maximum_filter(img, size=3)
    edge = (img > 0) & np.isfinite(lo) & (hi - lo > config.flying_jump_m)
    fly = edge & (rng.random(img.shape) < config.flying_chance)
    img[fly] = lo[fly] + rng.random(int(fly.sum())) * (hi[fly] - lo[fly])
    flat_fly = fly.ravel()
    part[flat_fly], mesh_px[flat_fly], tri_px[flat_fly] = PART_FLYING, -1, -1
    depth_mm = np.clip(np.round(img * 1000.0), 0, 65535).astype(np.uint16)
    shape = (config.height, config.width)
    return depth_mm, part.reshape(shape), mesh_px.reshape(shape), tri_px.reshape(shape)
