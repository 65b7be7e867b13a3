"""Lightning callbacks (EMA, rollout evaluation, zoo push), installed as ``dmzoo.callbacks``."""
