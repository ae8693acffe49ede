"""prune_eval: planning and executing pruning cuts with a Franka Panda, and the benchmark of methods.

The stages: ``robot`` (the Panda with a pruner, kinematics), ``spheres`` and ``collision`` (the
compiled sphere checker), ``scene`` (PyBullet), ``poses`` (pose generating, base poses), ``ik/``
(IKFlow, TRAC-IK, the reference set), ``plan/`` (RRT-Connect, OMPL, smoothing), ``servo``
(execution and PBS), ``methods`` (the seven methods and ours), ``trees`` (trees from a dataset),
``runner`` (runs), ``record`` (rerun), ``report``; ``cli`` is ``prune-eval``.
"""

__version__ = "0.1.0"
