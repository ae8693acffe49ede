"""3DFin's tree individualization (its engine, dendromatics) of one row scan: the peer of ``prune-data split``.

Runs under a Python with dendromatics installed, apart from the toolchain's environment (3DFin
pins scipy < 1.17 and scikit-learn < 1.8); ``row_bench.py --peer-python`` calls it per row:

    python3.11 -m venv peer && peer/bin/pip install dendromatics==0.7.0 lazrs
    peer/bin/python benchmarks/peer_3dfin.py ROW.laz OUT.npz

The steps and parameters are those of 3DFin's standalone processing (``3DFinconfig.ini``
defaults) for a cloud that is not height-normalised and not noisy: a cloth-simulation DTM
(cloth resolution 0.45 m), cleaned, heights above it; vertical stems found in a horizontal
stripe by verticality clustering (2 iterations); each point to the stem axis nearest in 3D
within ``maximum_d`` (15 m). Two changes, written in the output. The stripe: 3DFin's default
(0.7-3.5 m, and stems spanning 0.7 m of it) is made for forest trees and lies above where
apple trunks branch; the orchard stripe is the trunk slice ``prune-data split`` looks in
(0.15-0.6 m) with stems spanning 0.3 m of it. The fewest points of a stem in the stripe: 100,
not 1000, as 3DFin's own error advises when an orchard trunk's stripe holds fewer. Like 3DFin,
it reads the whole file into memory.

Writes ``OUT.npz``: ``tree`` (per point, its stem's id, 3DFin's plus one; 0 for none), ``ids``,
``stems_xy`` (the centroid of stem ``ids[k]`` in the file's coordinates, row k), ``seconds`` and
``settings``; prints one JSON line last (CSF prints its own progress before it).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import io
import json
import time

import laspy
import numpy as np


def main() -> None:
    import dendromatics as dm

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("row", help="Row scan (LAS/LAZ).")
    parser.add_argument("out", help="The .npz to write.")
    parser.add_argument("--stripe", type=float, nargs=2, default=(0.15, 0.6), metavar=("LOW_M", "HIGH_M"),
                        help="Stripe above the ground that stems are found in [default: 0.15 0.6].")
    parser.add_argument("--height-range", type=float, default=0.3, help="Vertical span of a stem in the stripe, m [default: 0.3].")
    parser.add_argument("--stem-points", type=int, default=100, help="Fewest stripe points of a stem [default: 100].")
    args = parser.parse_args()
    settings = {"peer": f"dendromatics {importlib.metadata.version('dendromatics')}",
                "cloth_resolution_m": 0.45, "stripe_m": list(args.stripe), "height_range_m": args.height_range,
                "verticality_scale_m": 0.1, "verticality_threshold": 0.7, "stem_points": args.stem_points, "iterations": 2,
                "stripe_voxel_m": 0.02, "voxel_m": 0.035, "maximum_d_m": 15.0, "minimum_points": 20}
    las = laspy.read(args.row)
    xyz = np.column_stack([las.x, las.y, las.z])
    offset = np.floor(xyz.min(axis=0))
    coords = xyz - offset  # 3DFin's voxel codes hold 5 digits per coordinate: a local frame
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # 3DFin prints its progress
        dtm = dm.clean_cloth(dm.generate_dtm(coords, cloth_resolution=settings["cloth_resolution_m"]))
        z0 = dm.normalize_heights(coords, dtm)
        cloud = np.column_stack([coords, z0])
        low, high = args.stripe
        stripe = cloud[(z0 > low) & (z0 < high)]
        clust = dm.verticality_clustering(stripe, 0.1, 0.7, args.stem_points, 2, 0.02, 0.02, 5)
        assigned, trees, _ = dm.individualize_trees(
            cloud, clust, 0.035, 0.035, low, high, args.height_range, 15.0, 20, 1.5, 25, 0.3, 5, 0, 1, 2, 3,
            tree_id_field=-1)
    seconds = time.perf_counter() - t0
    stem = trees[:, 0].astype(np.int64)  # 3DFin's stem ids start at 0
    ids = stem + 1
    got = np.nan_to_num(assigned[:, 4], nan=-1.0).astype(np.int64)
    tree = np.where(np.isin(got, stem), got + 1, 0)  # 0: beyond maximum_d of every axis (3DFin's NO_ID)
    stems_xy = trees[:, 4:6] + offset[:2]
    np.savez(args.out, tree=tree, ids=ids, stems_xy=stems_xy, seconds=seconds, settings=json.dumps(settings))
    print(json.dumps({"row": args.row, "points": len(tree), "stems": len(ids), "seconds": seconds}))


if __name__ == "__main__":
    main()
