"""The files shipped inside the package: the Panda-with-pruner URDF and the IK flow's weights.

Located without importing the evaluation stack, so ``prune-eval info`` can say where they are
in an install that lacks the ``eval`` extra.
"""

from __future__ import annotations

from pathlib import Path

ASSETS = Path(__file__).parent / "assets" / "panda"
URDF_PATH = ASSETS / "panda_pruner.urdf"
WEIGHTS_PATH = Path(__file__).parent / "assets" / "ikflow" / "panda_pruner_flow.pt"
