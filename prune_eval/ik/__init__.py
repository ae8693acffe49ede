"""Inverse kinematics of the Panda with pruner: our IKFlow (``flow``), its refinement and one API
for every solver (``solvers``), TRAC-IK through pytracik, and the analytical reference set
(``analytic``) that measures diversity.
"""
