"""prune_data: from tree scans to labelled clouds, skeletons, cuts and a versioned dataset.

Stages, one module each: ``io`` (read/write clouds), ``frames`` (rigid transforms),
``segment`` (ground, crop, clustering, outliers), ``register`` (global + ICP alignment),
``change`` (kd-tree change detection), ``label`` (the whole ``prune-data label`` pipeline)
and ``synth`` (synthetic trees with ground truth).
"""

__version__ = "0.1.0"
