"""DiffuserLite: level segments, frozen endpoints, refinement between waypoints, learning a toy task, export."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from dmzoo.algos import load_export, save_export
from dmzoo.algos.diffuser_lite import DiffuserLite, cut_level_segments, level_points
from dmzoo.data import TrajectoryDataModule
from dmzoo.data.store import EpisodeStore

STEP = 0.1  # toy dynamics: p' = p + STEP * a, |a_i| <= 1
LENGTH, EPISODES = 40, 60
TINY = {"jumps": [4, 1], "coarse_points": 5, "network": "LNResnet",
        "network_params": {"hidden_dim": 128, "n_blocks": 2, "dropout": 0.0, "emb_dim": 32},
        "critic": {"hidden_dim": 64, "n_layers": 2}, "inverse_dynamics": {"hidden_dim": 64, "n_layers": 2},
        "ema_start": 10**9}  # the EMA copies follow the weights exactly (short plain-loop training)


def toy_step(pos: np.ndarray, goal: np.ndarray, rng: np.random.Generator, noise: float = 0.2) -> np.ndarray:
    """The demonstrator of the goal-reaching toy: a saturated proportional law plus noise."""
    return np.clip(4.0 * (goal - pos) + rng.normal(0.0, noise, pos.shape), -1.0, 1.0)


def write_goal_store(path: Path, seed: int = 0) -> Path:
    """A point in the plane driven to a per-episode goal; obs = [x, y, goal_x, goal_y], reward 1 near the goal."""
    rng = np.random.default_rng(seed)
    with EpisodeStore.create(path, attrs={"source": "unit"}) as store:
        for _ in range(EPISODES):
            pos, goal = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
            obs, act = [], []
            for _ in range(LENGTH):
                a = toy_step(pos, goal, rng)
                obs.append(np.concatenate([pos, goal]))
                act.append(a)
                pos = pos + STEP * a
            obs_a = np.asarray(obs, np.float32)
            reward = (np.linalg.norm(obs_a[:, :2] - obs_a[:, 2:], axis=1) < 0.1).astype(np.float32)
            trunc = np.zeros(LENGTH, dtype=bool)
            trunc[-1] = True
            store.append_episode({"obs": obs_a, "action": np.asarray(act, np.float32), "reward": reward,
                                  "terminal": np.zeros(LENGTH, dtype=bool), "truncated": trunc})
    return path


def rollout_final_distance(policy, starts: np.ndarray, goals: np.ndarray, steps: int) -> np.ndarray:
    """Final distance to the goal after ``steps`` steps of the toy dynamics under ``policy(obs) -> actions``."""
    pos = starts.copy()
    for _ in range(steps):
        a = np.clip(np.asarray(policy(np.concatenate([pos, goals], axis=1))), -1.0, 1.0)
        pos = pos + STEP * a
    return np.linalg.norm(pos - goals, axis=1)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> DiffuserLite:
    torch.manual_seed(0)
    store = write_goal_store(tmp_path_factory.mktemp("lite") / "goal.zarr")
    dm = TrajectoryDataModule(store, horizon=17, padding="none", batch_size=64, seed=0)
    dm.setup("fit")
    module = DiffuserLite(4, 2, **TINY, goal_dims=[2, 3], optimizer={"lr": 2e-3, "schedule": "constant"}, seed=0)
    module.fit_normalizers(dm)
    gen = torch.Generator().manual_seed(0)
    step = 0
    while step < 600:
        for batch in dm.train_dataloader():
            module.update(batch, gen)
            module.updates += 1
            step += 1
            if step >= 600:
                break
    return module.eval()


def test_level_points_and_errors() -> None:
    assert level_points([16, 4, 1], 9) == [9, 5, 5]
    assert level_points([8, 1], 5) == [5, 9]
    for jumps in ([4, 2], [4, 3, 1], [1, 4, 1], []):
        with pytest.raises(ValueError):
            level_points(jumps, 5)
    with pytest.raises(ValueError, match="coarse_points"):
        level_points([4, 1], 1)


def test_cut_level_segments_rows() -> None:
    # rows numbered 0..T-1 in every feature: the cut segments show exactly which rows were taken
    t = 33
    x = torch.arange(t, dtype=torch.float32)[None, :, None].expand(50, t, 3).contiguous()
    coarse, mid, fine = cut_level_segments(x, [8, 2, 1], 5, torch.Generator().manual_seed(0))
    assert torch.equal(coarse[0, :, 0], torch.tensor([0.0, 8, 16, 24, 32]))
    for seg, jump, span in ((mid, 2, 8), (fine, 1, 2)):
        rows = seg[:, :, 0]
        assert torch.equal(rows[:, 1:] - rows[:, :-1], torch.full_like(rows[:, 1:], float(jump)))
        assert torch.equal(rows[:, -1] - rows[:, 0], torch.full_like(rows[:, 0], float(span)))
        assert rows.min() >= 0 and rows.max() <= t - 1
    assert len(torch.unique(mid[:, 0, 0])) > 5  # offsets are random per sample
    with pytest.raises(ValueError, match="segments"):
        cut_level_segments(x[:, :32], [8, 2, 1], 5)


def test_frozen_endpoints_exact_at_every_solver_step() -> None:
    torch.manual_seed(0)
    module = DiffuserLite(4, 2, **TINY, goal_dims=[2, 3]).eval()
    obs = torch.rand(3, 4) * 2 - 1
    out = module.plan(obs, steps=3, candidates=4, generator=torch.Generator().manual_seed(1))
    coarse = out.trajectory
    obs_n = module.obs_normalizer.normalize(obs)
    assert torch.equal(coarse[:, 0], obs_n)
    assert torch.equal(out.candidates[:, :, :, 2:], obs_n[:, None, None, 2:].expand(-1, 4, 5, -1))  # goal columns
    assert torch.equal(out.index, out.scores.argmax(1))
    _, fine = module.refine(coarse, steps=3, generator=torch.Generator().manual_seed(2))
    assert torch.equal(fine[:, 0], coarse[:, 0]) and torch.equal(fine[:, -1], coarse[:, 1])
    # every intermediate state of a fine-level solve keeps both endpoints (and the goal) bit for bit
    prior = torch.zeros(3, module.points[1], 4)
    prior[:, 0], prior[:, -1] = coarse[:, 0], coarse[:, 1]
    prior[:, :, 2:] = coarse[:, :1, 2:]
    traj = module.fine_levels_ema[0].sample(prior, "euler", 4, fix_mask=module.level_mask(1), return_trajectory=True,
                                            generator=torch.Generator().manual_seed(2)).trajectory
    assert traj.shape[0] == 5
    for x in traj:
        assert torch.equal(x[:, 0], prior[:, 0]) and torch.equal(x[:, -1], prior[:, -1])
        assert torch.equal(x[:, :, 2:], prior[:, :, 2:])
        assert not torch.equal(x[:, 1, :2], prior[:, 1, :2])  # the interior is generated


def test_goal_at_end_freezes_goal_into_last_waypoint() -> None:
    torch.manual_seed(0)
    module = DiffuserLite(4, 2, **TINY, goal_dims=[2, 3], position_dims=[0, 1]).eval()
    obs = torch.tensor([[0.1, -0.2, 0.7, 0.5]])
    coarse = module.plan(obs, steps=2, candidates=3, goal_at_end=True).trajectory
    last = module.obs_normalizer.unnormalize(coarse[:, -1])
    assert torch.allclose(last[:, :2], obs[:, 2:], atol=1e-5)
    with pytest.raises(ValueError, match="goal_at_end"):
        DiffuserLite(4, 2, **TINY).plan(obs, goal_at_end=True)


def test_fine_level_interpolates_between_coarse_waypoints(trained: DiffuserLite) -> None:
    rng = np.random.default_rng(1)
    obs = torch.tensor(np.concatenate([rng.uniform(-1, 1, (64, 2)), rng.uniform(-1, 1, (64, 2))], 1),
                       dtype=torch.float32)
    coarse = trained.plan(obs, steps=4, candidates=1, generator=torch.Generator().manual_seed(0)).trajectory
    _, fine = trained.refine(coarse, steps=4, generator=torch.Generator().manual_seed(0))
    fine_xy = trained.obs_normalizer.unnormalize(fine)[:, :, :2]
    a, b = fine_xy[:, :1], fine_xy[:, -1:]
    chord = a + (b - a) * torch.linspace(0, 1, fine.shape[1])[None, :, None]
    # the demonstrator moves almost straight over 4 steps (its windows deviate from their chord by
    # 0.027 on average, measured): the refined interior must lie near the chord between the two
    # frozen waypoints and in order along it
    deviation = (fine_xy[:, 1:-1] - chord[:, 1:-1]).norm(dim=-1).mean()
    assert deviation < 0.25 * (b - a).norm(dim=-1).mean()
    progress = ((fine_xy - a) * (b - a)).sum(-1) / (b - a).pow(2).sum(-1).clamp_min(1e-6)
    moving = (b - a).norm(dim=-1)[:, 0] > 0.2
    assert moving.sum() > 10
    assert (progress[moving, 1:] >= progress[moving, :-1] - 0.1).float().mean() > 0.9


def test_learns_goal_reaching_better_than_chance(trained: DiffuserLite) -> None:
    rng = np.random.default_rng(2)
    starts, goals = rng.uniform(-1, 1, (32, 2)), rng.uniform(-1, 1, (32, 2))
    agent = trained.make_agent(seed=0, steps=2, candidates=4)
    learned = rollout_final_distance(lambda o: agent.act(o)[:, 0], starts, goals, 25)
    random_policy = np.random.default_rng(3)
    chance = rollout_final_distance(lambda o: random_policy.uniform(-1, 1, (o.shape[0], 2)), starts, goals, 25)
    initial = np.linalg.norm(starts - goals, axis=1)
    # 25 steps of 0.1 cover 2.5 > any start-goal distance in the square, so the demonstrator ends
    # at the goal; uniform random actions leave the distance about where it started
    assert learned.mean() < 0.3 * initial.mean()
    assert learned.mean() < 0.3 * chance.mean()


def test_export_round_trip_acts_identically(trained: DiffuserLite, tmp_path: Path) -> None:
    folder = save_export(trained, tmp_path / "export")
    loaded = load_export(folder)
    obs = np.array([[0.3, -0.4, -0.5, 0.6]], dtype=np.float32)
    a = trained.make_agent(seed=5).act(obs)
    b = loaded.make_agent(seed=5).act(obs)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="unknown sampling"):
        loaded.make_agent(seed=0, stpes=2)


def test_trains_through_the_generic_training_path(tmp_path: Path) -> None:
    from dmzoo.train import compose_config, train

    rng = np.random.default_rng(0)
    with EpisodeStore.create(tmp_path / "maze.zarr") as store:  # PointMaze's layout: obs (4) + info/goal (2)
        for _ in range(4):
            pos = np.cumsum(rng.normal(0, 0.05, (30, 2)), 0)
            trunc = np.zeros(30, dtype=bool)
            trunc[-1] = True
            store.append_episode({"obs": np.concatenate([pos, np.gradient(pos, axis=0)], 1).astype(np.float32),
                                  "info/goal": np.zeros((30, 2), np.float32), "reward": np.zeros(30, np.float32),
                                  "action": rng.uniform(-1, 1, (30, 2)).astype(np.float32),
                                  "terminal": np.zeros(30, dtype=bool), "truncated": trunc})
    cfg = compose_config([
        "experiment=diffuser_lite_pointmaze_umaze_cpu", f"task.dataset={tmp_path / 'maze.zarr'}",
        "algo.params.jumps=[4,1]", "algo.params.coarse_points=3", "algo.datamodule_params.horizon=9",
        "algo.batch_size=16", "net.params.d_model=16", "net.params.n_heads=2", "net.params.depth=1",
        "trainer.max_steps=3", "logger.tensorboard=false", "trainer.enable_progress_bar=false",
        "trainer.enable_model_summary=false"])
    result = train(cfg, run_dir=tmp_path / "run")
    assert result.metrics["gradient_steps"] == 3 and int(result.module.updates) == 3
    loaded = load_export(result.export_dir)
    assert loaded.points == [3, 5] and loaded.goal_dims == [4, 5]
    action = loaded.make_agent(seed=0, candidates=2).act(np.zeros((2, 6), np.float32))
    assert action.shape == (2, 1, 2) and np.all(np.abs(action) <= 1.0)
