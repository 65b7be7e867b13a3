"""``EMA``: an exponential moving average of the trainable weights with diffusers-style warm-up.

The decay at optimizer step ``n`` (counted from ``start_step``) is

    decay(n) = clip(1 - (1 + n / inv_gamma) ** -power, min_decay, max_decay)

(diffusers' ``EMAModel`` / Diffusion Policy's ``EMAModel``, the schedule of the paper's EMA
study), so early averages forget the random initialisation quickly and late ones average over
about ``1 / (1 - max_decay)`` steps. ``power=2/3`` suits runs of ~1e6 steps, ``3/4`` shorter ones.

Why not Lightning's ``EMAWeightAveraging``: it keeps a deep copy of the whole module in an
``AveragedModel`` (normaliser buffers and all) and swaps module objects, whereas here the average
is a dict of tensors, one per trainable parameter. That dict is the callback's checkpoint state,
so a resumed run continues the very same average (bit for bit), and :meth:`averaged_state_dict`
gives the export the module's own state dict with the averaged parameters in it. Under DDP every
rank updates its own copy from identical weights, so the averages stay identical without
communication.

The averaged weights are swapped in for validation and, through :meth:`averaged_weights`, for
rollout evaluation (:class:`dmzoo.callbacks.rollout.RolloutEvaluation` looks for it) and export.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import Callback


class EMA(Callback):
    """Exponential moving average of the trainable parameters.

    Args:
        max_decay: the decay the warm-up approaches (0.9999 in image generation; the paper's study
            finds high rates best for decision making too).
        min_decay: lower bound of the decay.
        inv_gamma, power: warm-up shape (see the module docstring); ``power=0`` disables warm-up
            (the decay is ``max_decay`` from the first step).
        start_step: optimizer steps before averaging starts (the average copies the weights until then).
        update_every: update every N optimizer steps (the decay is applied once per update).
        validate_with_ema: swap the averaged weights in during validation.
    """

    def __init__(self, max_decay: float = 0.9999, min_decay: float = 0.0, inv_gamma: float = 1.0, power: float = 0.75,
                 start_step: int = 0, update_every: int = 1, validate_with_ema: bool = True) -> None:
        super().__init__()
        if not 0.0 <= min_decay <= max_decay < 1.0:
            raise ValueError(f"need 0 <= min_decay <= max_decay < 1, got min_decay={min_decay}, max_decay={max_decay}")
        if inv_gamma <= 0 or power < 0:
            raise ValueError(f"inv_gamma must be > 0 and power >= 0, got inv_gamma={inv_gamma}, power={power}")
        if update_every < 1 or start_step < 0:
            raise ValueError(f"update_every must be >= 1 and start_step >= 0, got {update_every} and {start_step}")
        self.max_decay, self.min_decay = float(max_decay), float(min_decay)
        self.inv_gamma, self.power = float(inv_gamma), float(power)
        self.start_step, self.update_every = int(start_step), int(update_every)
        self.validate_with_ema = validate_with_ema
        self.shadow: dict[str, torch.Tensor] | None = None
        self.num_updates = 0
        self._pending: dict[str, Any] | None = None
        self._backup: dict[str, torch.Tensor] | None = None

    # -- the schedule ------------------------------------------------------------------------
    def decay(self, step: int) -> float:
        """The decay used by the update after ``step`` optimizer steps since ``start_step`` (step >= 1)."""
        if self.power == 0.0:
            return self.max_decay
        value = 1.0 - (1.0 + step / self.inv_gamma) ** -self.power
        return min(max(value, self.min_decay), self.max_decay)

    @staticmethod
    def _trainable(pl_module: pl.LightningModule) -> dict[str, torch.nn.Parameter]:
        return {name: p for name, p in pl_module.named_parameters() if p.requires_grad}

    def _ensure(self, pl_module: pl.LightningModule) -> None:
        if self._pending is not None:
            params = self._trainable(pl_module)
            shadow = self._pending["shadow"]
            if set(shadow) != set(params):
                raise ValueError(f"EMA state holds {len(shadow)} tensors that do not match the module's {len(params)} "
                                 "trainable parameters; was the checkpoint written by another model?")
            self.shadow = {k: shadow[k].to(device=params[k].device, dtype=params[k].dtype).clone() for k in params}
            self.num_updates = int(self._pending["num_updates"])
            self._pending = None
        if self.shadow is None:
            self.shadow = {k: p.detach().clone() for k, p in self._trainable(pl_module).items()}

    # -- hooks -------------------------------------------------------------------------------
    def on_fit_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._ensure(pl_module)

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        self._ensure(pl_module)
        step = trainer.global_step  # optimizer steps taken so far (after this batch's step)
        if step <= self.start_step:
            self.shadow = {k: p.detach().clone() for k, p in self._trainable(pl_module).items()}
            return
        if (step - self.start_step) % self.update_every:
            return
        decay = self.decay(step - self.start_step)
        assert self.shadow is not None
        with torch.no_grad():
            for name, p in self._trainable(pl_module).items():
                self.shadow[name].lerp_(p.detach(), 1.0 - decay)
        self.num_updates += 1

    def on_validation_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self.validate_with_ema and self._backup is None and (self.shadow is not None or self._pending is not None):
            self._swap_in(pl_module)

    def on_validation_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self._backup is not None:
            self._swap_out(pl_module)

    # -- swapping ----------------------------------------------------------------------------
    def _swap_in(self, pl_module: pl.LightningModule) -> None:
        self._ensure(pl_module)
        assert self.shadow is not None
        params = self._trainable(pl_module)
        self._backup = {k: p.detach().clone() for k, p in params.items()}
        with torch.no_grad():
            for k, p in params.items():
                p.copy_(self.shadow[k])

    def _swap_out(self, pl_module: pl.LightningModule) -> None:
        assert self._backup is not None
        with torch.no_grad():
            for k, p in self._trainable(pl_module).items():
                p.copy_(self._backup[k])
        self._backup = None

    @contextlib.contextmanager
    def averaged_weights(self, pl_module: pl.LightningModule) -> Iterator[None]:
        """Within the block the module holds the averaged weights; the training weights come back after."""
        if self._backup is not None:  # already swapped (e.g. a rollout inside validation)
            yield
            return
        self._swap_in(pl_module)
        try:
            yield
        finally:
            self._swap_out(pl_module)

    def averaged_state_dict(self, pl_module: pl.LightningModule) -> dict[str, torch.Tensor]:
        """The module's ``state_dict`` (buffers included) with the averaged parameters in place of the trained ones."""
        self._ensure(pl_module)
        assert self.shadow is not None
        state = {k: v.detach().clone() for k, v in pl_module.state_dict().items()}
        for k, v in self.shadow.items():
            state[k] = v.detach().clone()
        return state

    # -- checkpointing -----------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        if self.shadow is None and self._pending is not None:
            return dict(self._pending)
        shadow = {} if self.shadow is None else {k: v.detach().cpu().clone() for k, v in self.shadow.items()}
        return {"shadow": shadow, "num_updates": self.num_updates}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        # applied on the first hook that sees the module (it fixes devices and checks the names)
        self._pending = {"shadow": dict(state_dict["shadow"]), "num_updates": int(state_dict.get("num_updates", 0))}
        self.shadow = None
        if not self._pending["shadow"]:
            self._pending = None
