"""prune_data: from tree scans to labelled clouds, skeletons, cuts and a versioned dataset.

Stages, one module each: ``io`` (read/write clouds), ``frames`` (rigid transforms),
``segment`` (ground, crop, clustering, outliers), ``register`` (global + ICP alignment),
``change`` (kd-tree change detection), ``label`` (the whole ``prune-data label`` pipeline),
``skeleton`` (reconstruction), ``cuts`` (cut defining), ``treegraph`` (skeletons), ``dataset``,
``dataset_io`` and ``schema`` (the versioned tree dataset) and ``synth`` (synthetic trees with
ground truth). Around them: ``errors`` (the one error root), ``outputs`` (what a command may write)
and ``workers`` (pool workers that end with their command).
"""

__version__ = "0.1.0"
