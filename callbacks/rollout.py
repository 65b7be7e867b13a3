"""``RolloutEvaluation``: periodic and final environment rollouts of the model being trained.

Every ``every_n_steps`` optimizer steps (and/or when training ends) the callback builds the
module's agent with the configured sampling options (``pl_module.make_agent(**sampling)``, or the
module itself if it has ``act``; see :mod:`dmzoo.envs.agent`), evaluates it with
:func:`dmzoo.envs.evaluate.evaluate` - on every DDP rank, each running a disjoint share of the
episodes - and logs the summary under ``prefix`` through the trainer's loggers. It keeps the best
score (and its step), which also survive checkpoint resumes.

Weights: when the trainer has a weight-averaging (EMA) callback, the averaged weights are swapped
in for the rollout and swapped back after. A callback offering an ``averaged_weights(pl_module)``
context manager is used through it; Lightning's own ``WeightAveraging`` is swapped the way it
swaps itself for validation.

Training is not perturbed: the torch (CPU and CUDA), numpy and python RNG states are saved before
and restored after the rollout, the rollout draws from generators seeded by ``seed``, and the
module's train/eval mode is restored, so a run with the callback trains exactly the weights a run
without it trains.
"""

from __future__ import annotations

import contextlib
import random
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch
from lightning.pytorch.callbacks import Callback

from dmzoo.envs.agent import resolve_agent
from dmzoo.envs.evaluate import EvalResult, evaluate
from dmzoo.envs.registry import get_task


@contextlib.contextmanager
def preserved_rng_state() -> Iterator[None]:
    """Save the torch / CUDA / numpy / python RNG states and restore them on exit."""
    torch_state = torch.get_rng_state()
    cuda_states = torch.cuda.get_rng_state_all() if torch.cuda.is_available() and torch.cuda.is_initialized() else None
    np_state = np.random.get_state()
    py_state = random.getstate()
    try:
        yield
    finally:
        torch.set_rng_state(torch_state)
        if cuda_states is not None:
            torch.cuda.set_rng_state_all(cuda_states)
        np.random.set_state(np_state)
        random.setstate(py_state)


@contextlib.contextmanager
def averaged_weights(trainer: pl.Trainer, pl_module: pl.LightningModule) -> Iterator[bool]:
    """Swap in the weights of the trainer's weight-averaging callback, if any; yields whether it did."""
    from lightning.pytorch.callbacks import WeightAveraging

    for cb in trainer.callbacks:
        scope = getattr(cb, "averaged_weights", None)
        if callable(scope):
            with scope(pl_module):
                yield True
            return
    for cb in trainer.callbacks:
        if isinstance(cb, WeightAveraging) and getattr(cb, "_average_model", None) is not None:
            cb._swap_models(pl_module)  # the same swap Lightning does around validation
            try:
                yield True
            finally:
                cb._swap_models(pl_module)
            return
    yield False


class RolloutEvaluation(Callback):
    """Evaluate the (EMA) model by rollouts every N training steps and/or at the end of training.

    Args:
        task: registered task name.
        every_n_steps: evaluate when ``trainer.global_step`` is a positive multiple of this
            (``None``: only at the end).
        at_end: also evaluate when training ends (skipped if that step was just evaluated).
        episodes, num_envs, seed, vectorization, n_obs_steps, n_action_steps, max_episode_steps:
            passed to :func:`~dmzoo.envs.evaluate.evaluate`.
        sampling: options for ``pl_module.make_agent`` (e.g. ``{"solver": "ddim", "steps": 10}``).
        prefix: metric name prefix (``"eval/"`` gives ``eval/score``, ``eval/success_rate``, ...).
        mode: ``"max"`` or ``"min"``, which score counts as best.
        use_averaged_weights: swap in EMA weights when a weight-averaging callback is present.
        video_dir: if set, the first episode of each evaluation is saved under ``video_dir/step_N``.
    """

    def __init__(
        self,
        task: str,
        every_n_steps: int | None = None,
        at_end: bool = True,
        episodes: int = 10,
        num_envs: int = 1,
        seed: int = 0,
        sampling: dict[str, Any] | None = None,
        vectorization: str = "sync",
        n_obs_steps: int | None = None,
        n_action_steps: int | None = None,
        max_episode_steps: int | None = None,
        prefix: str = "eval/",
        mode: str = "max",
        use_averaged_weights: bool = True,
        video_dir: str | Path | None = None,
        progress: bool = False,
    ) -> None:
        super().__init__()
        get_task(task)  # fail at construction on a misspelt task
        if every_n_steps is not None and every_n_steps < 1:
            raise ValueError(f"every_n_steps must be >= 1 or None, got {every_n_steps}")
        if every_n_steps is None and not at_end:
            raise ValueError("RolloutEvaluation with every_n_steps=None and at_end=False would never evaluate")
        if mode not in ("max", "min"):
            raise ValueError(f"mode must be 'max' or 'min', got {mode!r}")
        self.task = task
        self.every_n_steps = every_n_steps
        self.at_end = at_end
        self.eval_kwargs = dict(
            episodes=episodes, num_envs=num_envs, seed=seed, vectorization=vectorization,
            n_obs_steps=n_obs_steps, n_action_steps=n_action_steps, max_episode_steps=max_episode_steps,
            progress=progress,
        )
        self.seed = int(seed)
        self.sampling = dict(sampling or {})
        self.prefix = prefix
        self.mode = mode
        self.use_averaged_weights = use_averaged_weights
        self.video_dir = Path(video_dir) if video_dir is not None else None
        self.best_score: float | None = None
        self.best_step: int | None = None
        self.last_result: EvalResult | None = None
        self._last_step: int | None = None

    # -- hooks -------------------------------------------------------------------------------
    def on_train_batch_end(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        step = trainer.global_step
        if self.every_n_steps and step > 0 and step % self.every_n_steps == 0 and step != self._last_step:
            self.run(trainer, pl_module)

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self.at_end and trainer.global_step != self._last_step:
            self.run(trainer, pl_module)

    # -- evaluation --------------------------------------------------------------------------
    def run(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> EvalResult:
        """Evaluate now, log the summary and update the best score."""
        step = trainer.global_step
        was_training = pl_module.training
        video = None if self.video_dir is None else self.video_dir / f"step_{step}"
        with preserved_rng_state():
            # the rollout's own random stream: the same at every evaluation, independent of training
            torch.manual_seed(self.seed)
            np.random.seed(self.seed % 2**32)
            random.seed(self.seed)
            scope = averaged_weights(trainer, pl_module) if self.use_averaged_weights else contextlib.nullcontext(False)
            try:
                with scope, torch.no_grad():
                    pl_module.eval()
                    agent = resolve_agent(pl_module, self.sampling)
                    result = evaluate(agent, self.task, device=pl_module.device, video_dir=video, **self.eval_kwargs)
            finally:
                pl_module.train(was_training)
        self._last_step = step
        self.last_result = result
        score = result.summary["score"]
        better = self.best_score is None or (score > self.best_score if self.mode == "max" else score < self.best_score)
        if better:
            self.best_score, self.best_step = score, step
        self._log(trainer, result)
        return result

    def _log(self, trainer: pl.Trainer, result: EvalResult) -> None:
        metrics = {f"{self.prefix}{k}": float(v) for k, v in result.summary.items()}
        metrics[f"{self.prefix}best_score"] = float(self.best_score)
        # callback_metrics lets ModelCheckpoint / EarlyStopping monitor e.g. "eval/score"
        for key, value in metrics.items():
            trainer.callback_metrics[key] = torch.tensor(value)
        if trainer.is_global_zero:
            for logger in trainer.loggers:
                logger.log_metrics(metrics, step=trainer.global_step)

    # -- checkpointing -----------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {"best_score": self.best_score, "best_step": self.best_step, "last_step": self._last_step}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.best_score = state_dict.get("best_score")
        self.best_step = state_dict.get("best_step")
        self._last_step = state_dict.get("last_step")
