"""A registered stand-in algorithm for the zoo tests."""

import numpy as np
import torch
from torch import nn

from dmzoo.algos import register_algorithm


@register_algorithm("test-zoo-policy")
class TinyPolicy(nn.Module):
    """A registered stand-in algorithm: a linear map whose output depends on solver and steps."""

    SOLVERS = ("ddpm", "ddim", "dpmsolver++")

    def __init__(self, obs_dim: int = 3, act_dim: int = 2):
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.net = nn.Linear(obs_dim, act_dim)
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.sampling_defaults = {"solver": "ddim", "steps": 10}

    def config_params(self):
        return {"obs_dim": self.obs_dim, "act_dim": self.act_dim}

    @torch.no_grad()
    def act(self, obs, solver: str = "ddim", steps: int = 10):
        if solver not in self.SOLVERS:
            raise ValueError(f"unknown solver {solver!r}")
        x = torch.as_tensor(np.asarray(obs), dtype=torch.float32) - self.obs_mean
        return (self.net(x) * (1.0 + self.SOLVERS.index(solver)) / steps).numpy()

    # sampling options every agent was made with, so tests can check they reach the model
    agent_requests: list = []

    def make_agent(self, solver: str | None = None, steps: int | None = None, seed: int = 0):
        solver = solver or self.sampling_defaults["solver"]
        steps = steps or self.sampling_defaults["steps"]
        TinyPolicy.agent_requests.append((solver, int(steps)))
        return _TinyAgent(self, solver, int(steps))


class _TinyAgent:
    def __init__(self, policy: TinyPolicy, solver: str, steps: int):
        self.policy, self.solver, self.steps = policy, solver, steps
        self.sampling = {"solver": solver, "steps": steps}

    def act(self, obs):
        return self.policy.act(obs, solver=self.solver, steps=self.steps)
