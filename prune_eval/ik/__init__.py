"""Inverse kinematics of the Panda with pruner: our IKFlow (``flow``), its refinement and one API
for every solver (``solvers``: IKFlow, TRAC-IK through pytracik, seeded damped least squares), and
the numerical reference set of the self-motion (``reference``) that measures diversity.
"""
