"""Lightning callbacks (EMA, rollout evaluation, zoo push), installed as ``dmzoo.callbacks``."""

from .ema import EMA
from .rollout import RolloutEvaluation

__all__ = ["EMA", "RolloutEvaluation"]
