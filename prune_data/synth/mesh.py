"""Triangle meshes of skeletons (tapered cylinders) and of orchard clutter.

Takes a :class:`~prune_data.treegraph.Skeleton` and gives one closed tapered cylinder
per edge (each piece watertight, with end caps), with the edge of every triangle so
that a ray hit can be traced back to the branch it struck; plus rough ground, poles,
wires and drip lines.

Usage::

    mesh = skeleton_mesh(skel)          # TriMesh(vertices, triangles, edge)
    write_ply(mesh, "tree.ply")
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prune_data.treegraph import Skeleton


@dataclass(frozen=True)
class TriMesh:
    """``vertices`` (V, 3) float64 m, ``triangles`` (T, 3) int64 (counter-clockwise seen from
    outside), ``edge`` (T,) int64: the skeleton vertex whose incoming edge the triangle
    belongs to (-1 for meshes not made from a skeleton)."""

    vertices: np.ndarray
    triangles: np.ndarray
    edge: np.ndarray


def _frames(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.where(np.abs(axis[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(axis, u)


def cylinders(start: np.ndarray, end: np.ndarray, r_start: np.ndarray, r_end: np.ndarray, *, sides: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Closed tapered cylinders, one per row; returns vertices and triangles (E * 4 * sides)."""
    e = start.shape[0]
    axis = end - start
    length = np.linalg.norm(axis, axis=1, keepdims=True)
    # a zero-length piece (a model's repeated point) is a flat disc: any axis frames it
    axis = np.where(length > 1e-12, axis / np.maximum(length, 1e-12), [[0.0, 0.0, 1.0]])
    u, w = _frames(axis)
    ang = 2 * np.pi * np.arange(sides) / sides
    ring = np.cos(ang)[None, :, None] * u[:, None, :] + np.sin(ang)[None, :, None] * w[:, None, :]
    bottom = start[:, None, :] + r_start[:, None, None] * ring
    top = end[:, None, :] + r_end[:, None, None] * ring
    per = 2 * sides + 2
    verts = np.concatenate([bottom, top, start[:, None, :], end[:, None, :]], axis=1).reshape(-1, 3)
    k = np.arange(sides)
    k1 = (k + 1) % sides
    b0, b1, t0, t1 = k, k1, sides + k, sides + k1
    cb, ct = 2 * sides, 2 * sides + 1
    local = np.concatenate([
        np.stack([b0, b1, t1], 1), np.stack([b0, t1, t0], 1),
        np.stack([np.full(sides, cb), b1, b0], 1), np.stack([np.full(sides, ct), t0, t1], 1),
    ])
    tris = (local[None, :, :] + (np.arange(e) * per)[:, None, None]).reshape(-1, 3)
    return verts, tris


def skeleton_mesh(skel: Skeleton, *, sides: int = 10, keep: np.ndarray | None = None) -> TriMesh:
    """One closed tapered cylinder per edge; ``keep`` (V,) bool selects the edges (into vertex v)."""
    r_start, r_end = skel.edge_radii()
    v = np.arange(1, skel.n_vertices)
    if keep is not None:
        v = v[keep[v]]
    verts, tris = cylinders(skel.xyz_m[skel.parent[v]], skel.xyz_m[v], r_start[v], r_end[v], sides=sides)
    return TriMesh(verts, tris, np.repeat(v, 4 * sides))


def sample_surface(mesh: TriMesh, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points spread uniformly over the mesh's area; returns (n, 3) points and the triangle of each."""
    tri = mesh.vertices[mesh.triangles]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    pick = rng.choice(len(tri), n, p=area / area.sum())
    u, v = rng.random((2, n))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[pick]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0]), pick


def merge(meshes: list[TriMesh]) -> TriMesh:
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return TriMesh(
        np.concatenate([m.vertices for m in meshes]),
        np.concatenate([m.triangles + o for m, o in zip(meshes, offsets)]),
        np.concatenate([m.edge for m in meshes]),
    )


def ground_mesh(rng: np.random.Generator, x_range: tuple[float, float], y_range: tuple[float, float], *, cell_m: float = 0.05, roughness_m: float = 0.01) -> TriMesh:
    """A rough height field: gentle undulation plus per-cell roughness, z near 0."""
    xs = np.arange(x_range[0], x_range[1] + cell_m, cell_m)
    ys = np.arange(y_range[0], y_range[1] + cell_m, cell_m)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    phase = rng.uniform(0, 2 * np.pi, 2)
    z = 0.03 * np.sin(0.7 * gx + phase[0]) * np.cos(0.5 * gy + phase[1]) + rng.normal(0, roughness_m, gx.shape)
    verts = np.column_stack([gx.ravel(), gy.ravel(), z.ravel()])
    nx, ny = gx.shape
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    a = (i * ny + j).ravel()
    b, c, d = a + ny, a + ny + 1, a + 1
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return TriMesh(verts, tris, np.full(len(tris), -1))


def rod_mesh(start, end, radius_m: float, *, sides: int = 10) -> TriMesh:
    """A straight closed cylinder (pole, wire, drip line)."""
    verts, tris = cylinders(np.atleast_2d(np.asarray(start, float)), np.atleast_2d(np.asarray(end, float)),
                            np.array([radius_m]), np.array([radius_m]), sides=sides)
    return TriMesh(verts, tris, np.full(len(tris), -1))


def write_ply(mesh: TriMesh, path: str | Path, *, overwrite: bool = True) -> None:
    """Write a mesh atomically: binary PLY (float64 vertices), or Wavefront OBJ for a ``.obj`` path."""
    from prune_data.outputs import Kind, atomic_path, obj_mark, ply_mark

    path = Path(path)
    verts = np.asarray(mesh.vertices, dtype="<f8")
    tris = np.asarray(mesh.triangles, dtype="<i4")
    with atomic_path(path, overwrite=overwrite) as tmp:
        if path.suffix.lower() == ".obj":
            with open(tmp, "w") as fh:
                fh.write(obj_mark(Kind.MESH) + "\n")
                np.savetxt(fh, verts, fmt="v %.6f %.6f %.6f")
                np.savetxt(fh, tris + 1, fmt="f %d %d %d")
            return
        faces = np.zeros(len(tris), dtype=[("n", "u1"), ("v", "<i4", (3,))])
        faces["n"], faces["v"] = 3, tris
        header = (f"ply\nformat binary_little_endian 1.0\n{ply_mark(Kind.MESH)}\nelement vertex {len(verts)}\n"
                  "property double x\nproperty double y\nproperty double z\n"
                  f"element face {len(tris)}\nproperty list uchar int vertex_indices\nend_header\n")
        tmp.write_bytes(header.encode() + verts.tobytes() + faces.tobytes())
