"""The methods of the evaluator: the paper's seven (DESIGN.md section 5) and ours, and one trial of a method.

A method is a composition of stage configs (``config.MethodConfig``); a trial (``trial.run_trial``)
runs the stages in turn. The stages, each a module with its config and result:

- ``pose_sampler``: approach and cut poses around the cut (``PoseSamplerConfig`` -> ``PoseSet``);
- ``ik_stage``: IK solutions of the goal poses (``IKConfig`` -> ``IKSet``);
- ``cost``: the cost L = H + J of each solution (``CostConfig`` -> ``Candidates``);
- ``precheck``: dry runs of the cheapest candidates' approach (``PreCheckConfig`` -> passing candidates);
- ``planner``: a path to the first candidate that plans (``PlannerConfig`` -> ``Planned``);
- ``executor``: the path and the cut on the true tree (``ExecutorConfig`` -> ``Executed``);
- the contact rule of execution and the dry runs (``prune_eval.contact.ContactConfig``).

``common`` holds the data types a trial takes and gives, ``cache`` the per-process set-up caches.

Usage::

    from prune_eval.methods import METHODS, Solvers, run_trial
    result, trace = run_trial(tree, base_index=0, cut_index=3, config=METHODS["holistic"],
                              solvers=Solvers.load(), seed=7)
"""

from prune_eval.methods.common import Cut, Failure, TreeModel, TrialResult, TrialTrace, sub_seed
from prune_eval.methods.config import METHODS, PAPER_METHODS, STAGES, MethodConfig, method_config, method_from_dict
from prune_eval.methods.ik_stage import Solvers
from prune_eval.methods.trial import BODY_REACH_M, REACH_M, run_trial

__all__ = ["BODY_REACH_M", "METHODS", "PAPER_METHODS", "REACH_M", "STAGES", "Cut", "Failure", "MethodConfig",
           "Solvers", "TreeModel", "TrialResult", "TrialTrace", "method_config", "method_from_dict", "run_trial",
           "sub_seed"]
