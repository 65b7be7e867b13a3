"""``ZooPush``: publish the (EMA) model to a zoo at the end of training, and optionally every N steps.

Each push exports the module (``config.yaml`` + ``model.safetensors``, see
:func:`dmzoo.algos.save_export`) with the averaged weights of the trainer's EMA callback when there
is one, writes the model card, and adds a revision to the zoo: the local zoo (``$DMZOO_HOME``) by
default, a local zoo folder, or a Hugging Face Hub repository. The latest rollout evaluation (a
:class:`~dmzoo.callbacks.rollout.RolloutEvaluation` listed *before* this callback in
``callbacks=[...]``, so it has run at the same step) goes into the card with the step it was
measured at. Pushes are atomic (see :mod:`dmzoo.zoo.local`); only global rank 0 pushes.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import Callback

from dmzoo.algos.export import save_export
from dmzoo.callbacks.rollout import averaged_weights
from dmzoo.zoo.api import publish
from dmzoo.zoo.hub import HubZoo
from dmzoo.zoo.local import EntryRef, LocalZoo, check_name


def _averaged_state(trainer: pl.Trainer, pl_module: pl.LightningModule) -> tuple[dict[str, torch.Tensor], bool]:
    """The module's state dict with the EMA weights in it, and whether an average was found."""
    for cb in trainer.callbacks:
        get = getattr(cb, "averaged_state_dict", None)
        if callable(get):
            return get(pl_module), True
    with averaged_weights(trainer, pl_module) as swapped:  # e.g. Lightning's own WeightAveraging
        state = {k: v.detach().clone() for k, v in pl_module.state_dict().items()}
    return state, swapped


class ZooPush(Callback):
    """Publish the model being trained as a zoo entry.

    Args:
        name: entry name (``name`` or ``org/name``; the repository for the Hub).
        zoo: ``None`` for the default local zoo, a local zoo folder, or ``"hf"`` / ``"hf://"`` for
            the Hub (endpoint and token from ``HF_ENDPOINT`` / the usual places).
        every_n_steps: also push when ``trainer.global_step`` is a positive multiple of this.
        at_end: push when training ends (skipped if that step was just pushed).
        task, dataset, default_solver, default_steps, training_command, data_card, tags,
            description: model-card fields (see :func:`dmzoo.zoo.build_card`).
        tag: local-zoo tag the final push also gets (e.g. ``"v1"``).
        require_ema: refuse to push raw weights when no EMA callback is present.
    """

    def __init__(self, name: str, zoo: str | None = None, every_n_steps: int | None = None, at_end: bool = True,
                 task: str | None = None, dataset: str | None = None, default_solver: str | None = None,
                 default_steps: int | None = None, training_command: str | None = None,
                 data_card: dict[str, Any] | None = None, tags: list[str] | None = None, description: str = "",
                 tag: str | None = None, require_ema: bool = False) -> None:
        super().__init__()
        self.hub = zoo is not None and str(zoo).startswith("hf")
        if every_n_steps is not None and every_n_steps < 1:
            raise ValueError(f"every_n_steps must be >= 1 or None, got {every_n_steps}")
        if every_n_steps is None and not at_end:
            raise ValueError("ZooPush with every_n_steps=None and at_end=False would never push")
        if self.hub:
            from dmzoo.zoo.hub import check_repo_id

            check_repo_id(name)
        else:
            check_name(name)
        self.name, self.zoo = name, zoo
        self.every_n_steps, self.at_end, self.tag, self.require_ema = every_n_steps, at_end, tag, require_ema
        self.card = {"task": task, "dataset": dataset, "default_solver": default_solver,
                     "default_steps": default_steps, "training_command": training_command, "data_card": data_card,
                     "tags": tags, "description": description}
        self.pushed: list[EntryRef] = []
        self._last_step: int | None = None

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        step = trainer.global_step
        if self.every_n_steps and step > 0 and step % self.every_n_steps == 0 and step != self._last_step:
            self.push(trainer, pl_module, final=False)

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self.at_end and trainer.global_step != self._last_step:
            self.push(trainer, pl_module, final=True)
        elif self.tag is not None and self.pushed and not self.hub and trainer.is_global_zero:
            # the last periodic push was at the final step: it is the final model, so it gets the tag
            zoo = LocalZoo(self.zoo) if self.zoo is not None else LocalZoo()
            zoo.tag(self.name, self.tag, self.pushed[-1].revision)

    def _evaluation(self, trainer: pl.Trainer) -> dict[str, Any] | None:
        for cb in trainer.callbacks:
            result = getattr(cb, "last_result", None)
            if result is not None and hasattr(result, "summary"):
                s = result.summary
                evaluation = {k: float(s[k]) for k in ("score", "score_ci_low", "score_ci_high", "success_rate")
                              if k in s}
                evaluation["episodes"] = int(s.get("episodes", 0))
                evaluation["step"] = getattr(cb, "_last_step", None)
                sampling = getattr(cb, "sampling", None) or {}
                evaluation.update({k: sampling[k] for k in ("solver", "steps") if k in sampling})
                return evaluation
        return None

    def push(self, trainer: pl.Trainer, pl_module: pl.LightningModule, final: bool = True) -> EntryRef | None:
        """Export and publish now (rank 0 only); returns the new entry, ``None`` on other ranks."""
        step = trainer.global_step
        self._last_step = step
        if not trainer.is_global_zero:
            return None
        state, averaged = _averaged_state(trainer, pl_module)
        if self.require_ema and not averaged:
            raise ValueError("ZooPush(require_ema=True) found no EMA callback on the trainer")
        card = {k: v for k, v in self.card.items() if v is not None}
        card["evaluation"] = self._evaluation(trainer)
        card["tags"] = [*(card.get("tags") or []), "ema" if averaged else "raw-weights"]
        zoo: Any = HubZoo() if self.hub else (LocalZoo(self.zoo) if self.zoo is not None else LocalZoo())
        with tempfile.TemporaryDirectory(prefix="dmzoo-zoopush-") as tmp:
            export = save_export(pl_module, Path(tmp) / "export", state_dict=state,
                                 extra_config={"trained_steps": int(step)})
            ref = publish(export, self.name, zoo=zoo, tag=self.tag if final else None, **card)
        self.pushed.append(ref)
        return ref

    def state_dict(self) -> dict[str, Any]:
        return {"last_step": self._last_step}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._last_step = state_dict.get("last_step")
