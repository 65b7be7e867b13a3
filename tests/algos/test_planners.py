"""Diffusion planners (Diffuser, Decision Diffuser) and their shared base: masks, ranking, guidance,
return conditioning, warm start, the planning agent and export.

The toy task: a point on a line, ``x' = x + 0.05 a``, with one constant action level per episode
(so an episode's direction is visible in every segment), a goal column ``g`` that is constant per
episode, and reward ``r = x``. The return of a segment is therefore a known, increasing function of
where its trajectory goes: more positive actions give higher returns.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from dmzoo.algos import load_export, save_export
from dmzoo.algos.decision_diffuser import DecisionDiffuser
from dmzoo.algos.diffuser import Diffuser
from dmzoo.algos.planner import TrajectoryPlanner, segment_values
from dmzoo.data.datamodule import TrajectoryDataModule
from dmzoo.data.store import EpisodeStore

HORIZON, OBS_DIM, ACTION_DIM = 8, 2, 1
UNET = {"model_dim": 8, "emb_dim": 8, "dim_mult": [1, 2]}
DIFFUSER_KW = dict(horizon=HORIZON, network_params=UNET, value={"params": {**UNET, "kernel_size": 3}},
                   goal_dims=[1], position_dims=[0], ema_start=0, ema_decay=0.9,
                   optimizer={"lr": 3e-3, "schedule": "constant"})
DD_KW = dict(horizon=HORIZON, network_params={"emb_dim": 16, "d_model": 32, "n_heads": 2, "depth": 1},
             condition={"name": "fourier_scalar", "embed_dim": 16, "dropout": 0.25}, goal_dims=[1],
             position_dims=[0], ema_start=0, ema_decay=0.9, optimizer={"lr": 2e-3, "schedule": "constant"})


def write_line_store(path: Path, episodes: int = 80, length: int = 40, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    with EpisodeStore.create(path, attrs={"source": "unit"}) as store:
        for _ in range(episodes):
            level = rng.uniform(-1, 1)
            action = np.clip(level + rng.normal(0, 0.05, (length, 1)), -1, 1).astype(np.float32)
            x = rng.uniform(-1, 1) + np.concatenate([[0.0], np.cumsum(0.05 * action[:-1, 0])])
            goal = np.full(length, rng.uniform(-1, 1))
            obs = np.stack([x, goal], axis=1).astype(np.float32)
            trunc = np.zeros(length, dtype=bool)
            trunc[-1] = True
            store.append_episode({"obs": obs, "action": action, "reward": x.astype(np.float32),
                                  "terminal": np.zeros(length, dtype=bool), "truncated": trunc})
    return path


@pytest.fixture(scope="module")
def line_dm(tmp_path_factory: pytest.TempPathFactory) -> TrajectoryDataModule:
    path = write_line_store(tmp_path_factory.mktemp("planners") / "line.zarr")
    dm = TrajectoryDataModule(path, horizon=HORIZON, batch_size=64, padding="none", discount=0.9)
    dm.setup("fit")
    return dm


def train(module: TrajectoryPlanner, dm: TrajectoryDataModule, iterations: int) -> TrajectoryPlanner:
    """A plain loop over :meth:`update` (the Lightning path is exercised separately)."""
    torch.manual_seed(0)
    module.fit_normalizers(dm)
    done = 0
    while done < iterations:
        for batch in dm.train_dataloader():
            module.update(batch, module.step_generator())
            module.updates += 1
            done += 1
            if done == iterations:
                break
    return module.eval()


@pytest.fixture(scope="module")
def diffuser(line_dm: TrajectoryDataModule) -> Diffuser:
    return train(Diffuser(OBS_DIM, ACTION_DIM, **DIFFUSER_KW), line_dm, 300)


@pytest.fixture(scope="module")
def decision_diffuser(line_dm: TrajectoryDataModule) -> DecisionDiffuser:
    return train(DecisionDiffuser(OBS_DIM, ACTION_DIM, **DD_KW), line_dm, 400)


def observations(n: int, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, OBS_DIM, generator=g) * 1.6 - 0.8


class RecordInputs:
    """Forward pre-hook that keeps every input the denoiser sees."""

    def __init__(self, module: nn.Module) -> None:
        self.inputs: list[torch.Tensor] = []
        self.handle = module.register_forward_pre_hook(lambda _, args: self.inputs.append(args[0].detach().clone()))

    def close(self) -> None:
        self.handle.remove()


# ---------------------------------------------------------------------------------- masks
@pytest.mark.parametrize("solver", ["ddpm", "ddim", "dpmsolver-2", "dpmsolver++2m", "sde-dpmsolver++2m"])
@pytest.mark.parametrize("warm", [False, True])
def test_frozen_state_and_goal_are_exact_at_every_solver_step(diffuser: Diffuser, solver: str, warm: bool) -> None:
    obs = observations(3)
    obs_n = diffuser.obs_normalizer.normalize(obs)
    previous = diffuser.plan(obs, candidates=2, steps=10).trajectory if warm else None
    hook = RecordInputs(diffuser.model_ema.denoiser)
    try:
        plan = diffuser.plan(obs, solver=solver, steps=6, candidates=2, w_cg=0.5, warm_start=warm,
                             warm_start_steps=3, previous=previous, generator=torch.Generator().manual_seed(0))
    finally:
        hook.close()
    assert len(hook.inputs) == plan.nfe >= (3 if warm else 6)
    expected_first = obs_n.repeat_interleave(2, dim=0)
    for x in hook.inputs:  # every network input: the current state and the goal, bit for bit
        assert torch.equal(x[:, 0, :OBS_DIM], expected_first)
        assert torch.equal(x[:, :, 1], expected_first[:, None, 1].expand(-1, HORIZON))
    assert torch.equal(plan.candidates[:, :, 0, :OBS_DIM], obs_n[:, None].expand(-1, 2, -1))
    assert torch.equal(plan.trajectory[:, :, 1], obs_n[:, None, 1].expand(-1, HORIZON))


def test_goal_at_end_freezes_the_last_position_to_the_goal(diffuser: Diffuser) -> None:
    obs = observations(4)
    plan = diffuser.plan(obs, candidates=1, steps=5, goal_at_end=True)
    goal_as_position = obs.clone()
    goal_as_position[:, 0] = obs[:, 1]
    want = diffuser.obs_normalizer.normalize(goal_as_position)[:, 0]
    assert torch.equal(plan.trajectory[:, -1, 0], want)
    assert diffuser.fix_mask(goal_at_end=True).sum() == diffuser.fix_mask().sum() + 1


def test_training_mask_and_loss_weight_follow_the_layout(diffuser: Diffuser) -> None:
    mask = diffuser.train_mask
    assert mask.shape == (HORIZON, OBS_DIM + ACTION_DIM)
    assert mask[0, :OBS_DIM].all() and not mask[0, OBS_DIM:].any()  # the first action is generated
    assert mask[:, 1].all() and not mask[1:, 0].any()
    weight = diffuser.loss_weight()
    assert weight[0, OBS_DIM] == 10.0 and weight.sum() == weight.numel() - 1 + 10.0


# ---------------------------------------------------------------------------------- ranking and guidance
class ToyValue(nn.Module):
    """A value whose optimum is known: the first action of the plan (column ``obs_dim`` of row 0)."""

    def log_prob(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        return x[:, 0, OBS_DIM] + 0.0 * t


def test_executed_action_comes_from_the_highest_value_candidate(diffuser: Diffuser) -> None:
    obs = observations(5)
    plan = diffuser.plan(obs, candidates=16, steps=5, w_cg=0.0, generator=torch.Generator().manual_seed(3))
    b = torch.arange(5)
    values = diffuser.value_fn.log_prob(plan.candidates.flatten(0, 1), torch.zeros(5 * 16)).view(5, 16)
    assert (values.max(1).values - values.min(1).values > 0).all()  # the ranking has something to decide
    assert torch.equal(plan.index, values.argmax(1))
    assert torch.allclose(plan.scores, values)
    chosen = plan.candidates[b, values.argmax(1)]
    assert torch.equal(plan.trajectory, chosen)
    want = diffuser.action_normalizer.unnormalize(chosen[:, :1, OBS_DIM:]).clamp(-1, 1)
    assert torch.equal(plan.actions, want)

    original = diffuser.value_fn
    try:  # with a value whose argmax is the largest first action, the executed action is the maximum
        diffuser.value_fn = ToyValue()
        plan = diffuser.plan(obs, candidates=16, steps=5, w_cg=0.0, generator=torch.Generator().manual_seed(3))
        first = diffuser.action_normalizer.unnormalize(plan.candidates[:, :, 0, OBS_DIM:]).clamp(-1, 1)
        assert torch.equal(plan.actions[:, 0, 0], first[..., 0].max(1).values)
    finally:
        diffuser.value_fn = original


def test_guidance_raises_the_value_of_the_plans(diffuser: Diffuser) -> None:
    """Classifier guidance with a value whose gradient is known (the first action): the guided plans
    score higher than the unguided ones drawn from the same noise, and more so with a larger weight
    (measured: -0.024, -0.003, +0.079 for w_cg = 0, 1, 10 with DDPM)."""
    obs = observations(64, seed=5)
    toy = ToyValue()

    def mean_value(w: float) -> float:
        total = 0.0
        for seed in range(4):  # the same noise for every weight
            plan = diffuser.plan(obs, candidates=1, steps=10, w_cg=w, generator=torch.Generator().manual_seed(seed))
            total += toy.log_prob(plan.trajectory, torch.zeros(len(obs))).mean().item()
        return total / 4

    original = diffuser.value_fn
    try:
        diffuser.value_fn = toy
        unguided, weak, strong = mean_value(0.0), mean_value(1.0), mean_value(10.0)
    finally:
        diffuser.value_fn = original
    assert unguided < weak < strong and strong > unguided + 0.05


def test_decision_diffuser_higher_target_return_gives_higher_return(decision_diffuser: DecisionDiffuser) -> None:
    obs = observations(64, seed=7)
    returns = {}
    for target in (0.1, 0.9):
        plan = decision_diffuser.plan(obs, target_return=target, w_cfg=1.5, steps=10,
                                      generator=torch.Generator().manual_seed(2))
        returns[target] = plan.states[:, :, 0].sum(1).mean().item()  # the toy reward is x: return = sum of x
    assert returns[0.9] > returns[0.1] + 1.0  # measured -3.5 and +3.7


def test_decision_diffuser_acts_through_inverse_dynamics(decision_diffuser: DecisionDiffuser,
                                                         line_dm: TrajectoryDataModule) -> None:
    dd = decision_diffuser
    plan = dd.plan(observations(8, seed=8), steps=10, generator=torch.Generator().manual_seed(4))
    want = dd.action_normalizer.unnormalize(dd.inverse_dynamics(plan.trajectory[:, 0], plan.trajectory[:, 1]))
    assert torch.equal(plan.actions[:, 0], want.clamp(-1, 1))
    assert plan.trajectory.shape == (8, HORIZON, OBS_DIM) and plan.scores is None
    # and the inverse dynamics learned the toy dynamics a = (x' - x) / 0.05 on dataset pairs
    batch = next(iter(line_dm.train_dataloader()))
    x = dd.batch_plans(batch)
    with torch.no_grad():
        pred = dd.action_normalizer.unnormalize(dd.inverse_dynamics(x[:, 0], x[:, 1]))[:, 0]
    corr = torch.corrcoef(torch.stack([pred, batch["action"][:, 0, 0]]))[0, 1]
    assert corr > 0.5  # measured 0.72 after 400 iterations; about 0 untrained


# ---------------------------------------------------------------------------------- warm start and the agent
class EchoDenoiser(nn.Module):
    """Predicts its input as the clean plan: the sampler's own behaviour, free of any training."""

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        return x


def test_warm_start_uses_few_steps_and_stays_near_the_previous_plan(diffuser: Diffuser) -> None:
    obs = observations(6)
    first = diffuser.plan(obs, candidates=1, steps=20, w_cg=0.0, generator=torch.Generator().manual_seed(0))
    original = diffuser.model_ema.denoiser
    try:
        diffuser.model_ema.denoiser = EchoDenoiser()
        warm = diffuser.plan(obs, candidates=1, w_cg=0.0, warm_start=True, warm_start_level=0.1,
                             warm_start_steps=2, previous=first.trajectory, generator=torch.Generator().manual_seed(1))
        cold = diffuser.plan(obs, candidates=1, steps=20, w_cg=0.0, generator=torch.Generator().manual_seed(1))
    finally:
        diffuser.model_ema.denoiser = original
    assert warm.nfe == 2 and cold.nfe == 20
    shifted = diffuser.shift_plan(first.trajectory)
    assert torch.equal(shifted[:, :-1], first.trajectory[:, 1:])
    free = ~diffuser.train_mask
    # from level 2 of 20 the plan is the shifted previous one plus sigma_2 * 0.5 * noise (sigma_2 ~ 0.16)
    near = (warm.trajectory - shifted)[:, free].abs().mean()
    far = (cold.trajectory - shifted)[:, free].abs().mean()
    assert near < 0.15 and near < 0.5 * far


def test_agent_keeps_plans_per_env_and_forgets_them_on_reset(diffuser: Diffuser) -> None:
    agent = diffuser.make_agent(seed=0, candidates=2, steps=8, warm_start=True, warm_start_steps=2)
    obs = observations(3).numpy()
    assert agent.act(obs).shape == (3, 1, ACTION_DIM) and agent.last_plan.nfe == 8
    agent.act(obs)
    assert agent.last_plan.nfe == 2  # every env warm-started
    agent.reset(np.array([True, False, False]))
    agent.act(obs)
    assert agent.last_plan.nfe == 8 + 2  # env 0 from noise, envs 1 and 2 warm
    agent.reset(np.ones(3, dtype=bool))
    agent.act(obs)
    assert agent.last_plan.nfe == 8
    cold = diffuser.make_agent(seed=0, candidates=2, steps=8)
    cold.act(obs)
    cold.act(obs)
    assert cold.last_plan.nfe == 8 and cold.n_obs_steps == 1 and cold.n_action_steps == 1


def test_agent_reports_action_chunks(line_dm: TrajectoryDataModule) -> None:
    module = Diffuser(OBS_DIM, ACTION_DIM, **{**DIFFUSER_KW, "action_steps": 3})
    module.fit_normalizers(line_dm)
    agent = module.make_agent(candidates=2, steps=3, warm_start=True, warm_start_steps=2)
    assert agent.n_action_steps == 3 and agent.act(observations(2).numpy()).shape == (2, 3, ACTION_DIM)
    shifted = module.shift_plan(agent.last_plan.trajectory)
    assert torch.equal(shifted[:, :-3], agent.last_plan.trajectory[:, 3:])
    assert module.act(observations(2), candidates=2, steps=3).shape == (2, 3, ACTION_DIM)


# ---------------------------------------------------------------------------------- export and training
@pytest.mark.parametrize("which", ["diffuser", "decision_diffuser"])
def test_export_reload_gives_identical_actions(which: str, request: pytest.FixtureRequest, tmp_path: Path) -> None:
    module = request.getfixturevalue(which)
    folder = save_export(module, tmp_path / which, state_dict=module.export_state_dict())
    loaded = load_export(folder)
    obs = observations(4)
    opts = {"steps": 5, "candidates": 4} if which == "diffuser" else {"steps": 5}
    a = module.plan(obs, generator=torch.Generator().manual_seed(9), **opts)
    b = loaded.plan(obs, generator=torch.Generator().manual_seed(9), **opts)
    assert torch.equal(a.actions, b.actions) and torch.equal(a.trajectory, b.trajectory)
    assert torch.equal(loaded.value_max, module.value_max)


def test_value_statistics_come_from_the_training_segments(diffuser: Diffuser, line_dm: TrajectoryDataModule) -> None:
    ds = line_dm.train_dataset
    batch = ds.__getitems__(np.arange(len(ds)))
    assert np.allclose(segment_values(ds), batch["value"])
    assert diffuser.value_min.item() == pytest.approx(float(batch["value"].min()), rel=1e-5)
    assert diffuser.value_max.item() == pytest.approx(float(batch["value"].max()), rel=1e-5)


def test_lightning_fit_counts_iterations(line_dm: TrajectoryDataModule, tmp_path: Path) -> None:
    import lightning as L

    module = DecisionDiffuser(OBS_DIM, ACTION_DIM, **DD_KW)
    module.fit_normalizers(line_dm)
    before = [p.detach().clone() for p in module.model_ema.parameters()]
    trainer = L.Trainer(max_steps=3 * 2, accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, default_root_dir=tmp_path)
    trainer.fit(module, datamodule=line_dm)
    assert int(module.updates) == 3 and trainer.global_step == 6  # two optimizers per batch
    assert any(not torch.equal(a, b) for a, b in zip(before, module.model_ema.parameters()))


# ---------------------------------------------------------------------------------- errors
def test_bad_options_are_rejected(diffuser: Diffuser) -> None:
    obs = observations(2)
    with pytest.raises(ValueError, match="unknown sampling option"):
        diffuser.plan(obs, w_cfg=2.0)
    with pytest.raises(ValueError, match="candidates"):
        diffuser.plan(obs, candidates=0)
    with pytest.raises(ValueError, match="cannot take"):
        diffuser.plan(obs, warm_start=True, warm_start_level=0.1, warm_start_steps=5,
                      previous=diffuser.plan(obs, steps=2, candidates=1).trajectory)
    with pytest.raises(ValueError, match="previous plans"):
        diffuser.plan(obs, warm_start=True, previous=torch.zeros(2, 3, 3))
    with pytest.raises(ValueError, match="goal_dims"):
        Diffuser(OBS_DIM, ACTION_DIM, horizon=HORIZON, network_params=UNET, goal_dims=[2])
    with pytest.raises(ValueError, match="horizon divisible"):
        Diffuser(OBS_DIM, ACTION_DIM, horizon=7, network_params=UNET)
    with pytest.raises(ValueError, match="goal_at_end"):
        Diffuser(OBS_DIM, ACTION_DIM, horizon=HORIZON, network_params=UNET).plan(obs, goal_at_end=True)


# ---------------------------------------------------------------------------------- configs
PRESETS = ["diffuser_pointmaze_umaze", "diffuser_pointmaze_medium", "diffuser_pointmaze_umaze_cpu",
           "decision_diffuser_pointmaze_umaze", "decision_diffuser_pointmaze_medium",
           "decision_diffuser_pointmaze_umaze_cpu", "decision_diffuser_pointmaze_medium_cpu",
           "diffuser_pointmaze_medium_cpu"]


@pytest.mark.parametrize("preset", PRESETS)
def test_planner_presets_build(preset: str) -> None:
    from dmzoo.train import build_module, compose_config

    cfg = compose_config([f"experiment={preset}"])
    module = build_module(cfg)
    assert isinstance(module, TrajectoryPlanner)
    assert module.horizon == 32 and module.goal_dims == [4, 5] and module.position_dims == [0, 1]
    assert module.obs_dim == 6 and module.action_dim == 2
    assert cfg["task"]["data"]["concat_keys"] == {"obs": ["obs", "info/goal"]}
    paper = not preset.endswith("_cpu")
    if paper:  # the paper's planner table: 20 steps, 64 candidates for Diffuser, batch 64, lr 3e-4
        assert module.sampling_defaults["steps"] == 20 and cfg["algo"]["batch_size"] == 64
        assert module.optimizer_params["lr"] == 3e-4
        assert module.sampling_defaults["candidates"] == (64 if isinstance(module, Diffuser) else 1)
        assert module.sampling_defaults["solver"] == ("ddpm" if isinstance(module, Diffuser) else "ddim")
