"""Synthetic trees with ground truth.

``pairs``: random cylinder trees, pruned, sampled as before/after scans with noise,
ground and pole clutter and a known misalignment; the data of the tests, the demo
and the labelling benchmark.
"""
