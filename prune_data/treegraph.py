"""Tree skeletons as graphs: vertices, parent links and radii, and what can be read off them.

Takes a skeleton (the DESIGN.md layout: vertex positions, parent index with -1 at the
root, radius per vertex) and gives children lists, per-edge start/end radii, branch
decomposition (leader, laterals, their sub-branches) and the Parquet table of
DESIGN.md section 4. Used by the simulator (true trees), the pruning rules, and
reconstruction.

Usage::

    skel = Skeleton(xyz_m, parent, radius_m)
    branches = skel.branches()
    write_skeleton_parquet(skel, "skeleton.parquet")
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from prune_data.errors import SkeletonError
from prune_data.outputs import Kind


@dataclass(frozen=True)
class Branch:
    """A chain of vertices from the first vertex after a junction to a tip.

    ``vertices`` in order from base to tip; ``parent_branch`` is -1 for the leader;
    ``junction`` the vertex on the parent branch it grows from (-1 for the leader).
    """

    index: int
    vertices: np.ndarray
    parent_branch: int
    junction: int
    order: int


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A tree skeleton.

    Attributes
    ----------
    xyz_m : (V, 3) float64
        Vertex positions, metres.
    parent : (V,) int64
        Parent vertex index; -1 at the root (exactly one root). Parents precede children.
    radius_m : (V,) float64
        Branch radius at each vertex, metres.
    """

    xyz_m: np.ndarray
    parent: np.ndarray
    radius_m: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        v = self.xyz_m.shape[0] if self.xyz_m.ndim else 0
        if self.xyz_m.shape != (v, 3) or v == 0:
            raise SkeletonError(f"skeleton vertices must be (V, 3) with V >= 1, got {self.xyz_m.shape}")
        if self.parent.shape != (v,) or self.radius_m.shape != (v,):
            raise SkeletonError(f"{v} vertices but {self.parent.shape} parents and {self.radius_m.shape} radii")
        if not (np.isfinite(self.xyz_m).all() and np.isfinite(self.radius_m).all()):
            raise SkeletonError("skeleton has NaN or infinite positions or radii")
        if not (self.parent < np.arange(v)).all():
            raise SkeletonError("skeleton parents must precede their children")
        if (self.parent == -1).sum() != 1 or self.parent[0] != -1 or (self.parent < -1).any():
            raise SkeletonError("skeleton vertex 0 must be the only root")

    @property
    def n_vertices(self) -> int:
        return int(self.xyz_m.shape[0])

    @cached_property
    def children(self) -> list[list[int]]:
        out: list[list[int]] = [[] for _ in range(self.n_vertices)]
        for v, p in enumerate(self.parent):
            if p >= 0:
                out[p].append(v)
        return out

    @cached_property
    def subtree_length_m(self) -> np.ndarray:
        """Total edge length of the subtree hanging below each vertex (edge to parent included)."""
        edge = np.zeros(self.n_vertices)
        has = self.parent >= 0
        edge[has] = np.linalg.norm(self.xyz_m[has] - self.xyz_m[self.parent[has]], axis=1)
        total = edge.copy()
        for v in range(self.n_vertices - 1, 0, -1):
            total[self.parent[v]] += total[v]
        return total

    @cached_property
    def main_child(self) -> np.ndarray:
        """For each vertex, the child that continues its branch (largest subtree), or -1 at tips."""
        out = np.full(self.n_vertices, -1, dtype=np.int64)
        for v, kids in enumerate(self.children):
            if kids:
                out[v] = max(kids, key=lambda c: (self.subtree_length_m[c], self.radius_m[c]))
        return out

    def edge_radii(self) -> tuple[np.ndarray, np.ndarray]:
        """Start and end radius of the edge into each vertex (the root's edge has length 0).

        An edge that continues its parent's branch tapers from the parent's radius; the
        first edge of a side branch starts at the branch's own radius, not the parent's.
        """
        r_end = self.radius_m.copy()
        r_start = self.radius_m.copy()
        p = self.parent
        cont = (p >= 0) & (self.main_child[np.maximum(p, 0)] == np.arange(self.n_vertices))
        r_start[cont] = self.radius_m[p[cont]]
        return r_start, r_end

    def branches(self) -> list[Branch]:
        """Decompose into branches: each follows main children from a side child to a tip."""
        out: list[Branch] = []
        branch_of = np.full(self.n_vertices, -1, dtype=np.int64)
        starts = [(0, -1, -1, 0)]
        while starts:
            start, parent_branch, junction, order = starts.pop(0)
            chain = [start]
            while self.main_child[chain[-1]] >= 0:
                chain.append(int(self.main_child[chain[-1]]))
            idx = len(out)
            branch_of[chain] = idx
            out.append(Branch(idx, np.asarray(chain, dtype=np.int64), parent_branch, junction, order))
            for v in chain:
                for c in self.children[v]:
                    if c != self.main_child[v]:
                        starts.append((c, idx, v, order + 1))
        return out

    def insert_on_edges(self, vertex: np.ndarray, t: np.ndarray, radius_m: np.ndarray) -> tuple[Skeleton, np.ndarray, np.ndarray]:
        """Insert a vertex on the edge into each ``vertex[k]``, at fraction ``t[k]`` from its parent.

        Returns the new skeleton (parents still precede children), the new index of each
        inserted vertex, and the new index of every old vertex.
        """
        vertex, t, radius_m = np.asarray(vertex), np.asarray(t, float), np.asarray(radius_m, float)
        n, m = self.n_vertices, len(vertex)
        xyz = np.concatenate([self.xyz_m, self.xyz_m[self.parent[vertex]] + t[:, None] * (self.xyz_m[vertex] - self.xyz_m[self.parent[vertex]])])
        parent = np.concatenate([self.parent, self.parent[vertex]])
        parent[vertex] = n + np.arange(m)
        radius = np.concatenate([self.radius_m, radius_m])
        # depth-first renumbering so that parents precede children again
        kids: list[list[int]] = [[] for _ in range(n + m)]
        for v in range(1, n + m):
            kids[parent[v]].append(v)
        order, stack = [], [0]
        while stack:
            v = stack.pop()
            order.append(v)
            stack.extend(reversed(kids[v]))
        new_of = np.empty(n + m, dtype=np.int64)
        new_of[order] = np.arange(n + m)
        order = np.asarray(order)
        new_parent = np.where(parent[order] >= 0, new_of[np.maximum(parent[order], 0)], -1)
        meta = {k: (np.concatenate([v, v[vertex]])[order] if isinstance(v, np.ndarray) and v.shape[:1] == (n,) else v)
                for k, v in self.meta.items()}
        skel = Skeleton(xyz_m=xyz[order], parent=new_parent, radius_m=radius[order], meta=meta)
        return skel, new_of[n:], new_of[:n]

    def subtree(self, v: int) -> np.ndarray:
        """Vertex indices of the subtree rooted at ``v`` (``v`` included)."""
        mask = np.zeros(self.n_vertices, dtype=bool)
        mask[v] = True
        for u in range(v + 1, self.n_vertices):
            if mask[self.parent[u]]:
                mask[u] = True
        return np.flatnonzero(mask)


def write_skeleton_parquet(skel: Skeleton, path: str | Path, *, extra: dict[str, np.ndarray] | None = None) -> None:
    """Write ``vertex_id, x, y, z, radius, parent`` (DESIGN.md) plus ``extra`` columns, atomically."""
    import pyarrow as pa

    from prune_data.io import write_parquet

    cols = {
        "vertex_id": pa.array(np.arange(skel.n_vertices, dtype=np.int32)),
        "x": pa.array(skel.xyz_m[:, 0]),
        "y": pa.array(skel.xyz_m[:, 1]),
        "z": pa.array(skel.xyz_m[:, 2]),
        "radius": pa.array(skel.radius_m.astype(np.float32)),
        "parent": pa.array(skel.parent.astype(np.int32)),
    }
    for name, values in (extra or {}).items():
        cols[name] = pa.array(values)
    write_parquet(path, pa.table(cols), overwrite=True, kind=Kind.SKELETON)


def read_skeleton_parquet(path: str | Path) -> Skeleton:
    """Read a skeleton written by :func:`write_skeleton_parquet`.

    Raises
    ------
    InputError
        The file is missing, not Parquet, or lacks the skeleton's columns.
    """
    import pyarrow.parquet as pq

    from prune_data.errors import InputError

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such skeleton file")
    try:
        t = pq.read_table(path).to_pandas()
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several types on a file that is not Parquet
        raise InputError(path, f"is not a Parquet table ({type(exc).__name__}: {' '.join(str(exc).split())[:160]})") from exc
    missing = [c for c in ("vertex_id", "x", "y", "z", "radius", "parent") if c not in t.columns]
    if missing:
        raise InputError(path, f"is not a skeleton table: no column(s) {', '.join(missing)}")
    if len(t) == 0:
        raise InputError(path, "holds no skeleton vertices")
    try:
        return _skeleton_of_table(t)
    except SkeletonError as exc:
        raise InputError(path, str(exc)) from exc


def _skeleton_of_table(t) -> Skeleton:
    order = np.argsort(t["vertex_id"].to_numpy())
    t = t.iloc[order]
    return Skeleton(
        xyz_m=t[["x", "y", "z"]].to_numpy(np.float64),
        parent=t["parent"].to_numpy(np.int64),
        radius_m=t["radius"].to_numpy(np.float64),
    )


def write_adtree_ply(skel: Skeleton, path: str | Path, *, overwrite: bool = False) -> None:
    """Write the skeleton in AdTree's layout: binary PLY, ``vertex`` x, y, z (float64, so that
    georeferenced coordinates stay exact: float32 steps are 0.5 m at UTM northings), radius
    (float32) and ``edge`` vertex_indices; one chain per branch, each side chain starting with a
    copy of its junction vertex, as AdTree writes them."""
    from prune_data.outputs import atomic_path, ply_mark

    verts: list[np.ndarray] = []
    edges: list[tuple[int, int]] = []
    for br in skel.branches():
        chain = ([br.junction] if br.junction >= 0 else []) + br.vertices.tolist()
        base = len(verts)
        for k, v in enumerate(chain):
            r = skel.radius_m[chain[1]] if (k == 0 and br.junction >= 0 and len(chain) > 1) else skel.radius_m[v]
            verts.append((*skel.xyz_m[v], r))
        edges.extend((base + k, base + k + 1) for k in range(len(chain) - 1))
    header = (
        f"ply\nformat binary_little_endian 1.0\n{ply_mark(Kind.SKELETON_PLY)}\n"
        f"element vertex {len(verts)}\nproperty double x\nproperty double y\nproperty double z\nproperty float radius\n"
        f"element edge {len(edges)}\nproperty list uint32 int vertex_indices\nend_header\n"
    ).encode()
    edge_rec = np.zeros(len(edges), dtype=np.dtype([("n", "<u4"), ("a", "<i4"), ("b", "<i4")]))
    edge_rec["n"] = 2
    if edges:
        edge_rec["a"], edge_rec["b"] = np.asarray(edges).T
    with atomic_path(path, overwrite=overwrite) as tmp:
        vertex_rec = np.array(verts, dtype=np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("r", "<f4")]))
        tmp.write_bytes(header + vertex_rec.tobytes() + edge_rec.tobytes())
