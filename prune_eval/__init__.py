"""prune_eval: planning and executing pruning cuts with a Franka Panda, and the benchmark of methods.

So far: ``cli`` (``prune-eval info``, which checks the simulation and planning stack).
"""

__version__ = "0.1.0"
