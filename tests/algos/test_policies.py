"""DiffusionPolicy and DiffusionBC: they learn, act inside the action bounds with every solver, export exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dmzoo.algos import DiffusionBC, DiffusionPolicy, load_export, save_export
from dmzoo.diffusion import VP_SOLVERS

OBS_DIM, ACT_DIM, BATCH = 5, 2, 32
LOW, HIGH = 0.0, 512.0  # PushT's action box (pixels)

# One tiny configuration per network the two algorithms offer.
CASES = {
    "dp-Chi_UNet1d": (DiffusionPolicy, dict(horizon=8, action_steps=4, network="Chi_UNet1d",
                                            network_params=dict(model_dim=8, emb_dim=8, dim_mult=[1, 2]))),
    "dp-Chi_Transformer": (DiffusionPolicy, dict(horizon=8, action_steps=4, network="Chi_Transformer",
                                                 network_params=dict(d_model=16, n_heads=2, n_layers=1,
                                                                     p_drop_attn=0.0))),
    "dp-DiT1d": (DiffusionPolicy, dict(horizon=8, action_steps=4, network="DiT1d",
                                       network_params=dict(emb_dim=8, d_model=16, n_heads=2, depth=1))),
    "dbc-Pearce_MLP": (DiffusionBC, dict(network="Pearce_MLP", network_params=dict(emb_dim=8, hidden_dim=32))),
    "dbc-DiT1d": (DiffusionBC, dict(network="DiT1d", network_params=dict(emb_dim=8, d_model=16, n_heads=2, depth=1))),
}


class _Rows:
    """The two methods of a DataModule that fit_normalizers uses."""

    def __init__(self, obs: np.ndarray, action: np.ndarray) -> None:
        self.rows = {"obs": obs, "action": action}

    def training_rows(self, key: str) -> np.ndarray:
        return self.rows[key]


def build(name: str, seed: int = 0) -> torch.nn.Module:
    cls, kwargs = CASES[name]
    torch.manual_seed(seed)
    module = cls(OBS_DIM, ACT_DIM, diffusion={"discrete_steps": 20}, seed=seed, **kwargs)
    rng = np.random.default_rng(1)
    module.fit_normalizers(_Rows(rng.uniform(0, 512, (500, OBS_DIM)), rng.uniform(LOW, HIGH, (500, ACT_DIM))))
    return module


def batch(module, seed: int = 0) -> dict[str, torch.Tensor]:
    """Actions that are a smooth function of the observation, so there is something to learn."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(BATCH, module.obs_steps, OBS_DIM, generator=g) * 512
    ramp = torch.linspace(0, 1, module.horizon)[None, :, None]
    action = (obs[:, -1:, :ACT_DIM] * (1 - 0.5 * ramp)).clamp(LOW, HIGH)
    return {"obs": obs, "action": action}


@pytest.mark.parametrize("name", list(CASES))
def test_training_decreases_the_loss(name: str) -> None:
    module = build(name)
    data = batch(module)
    opt = torch.optim.Adam(module.parameters(), lr=3e-3)
    losses = []
    for _ in range(40):
        loss = module.compute_loss(data)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    # noise-prediction MSE starts near 1 (unit-variance targets); 40 steps on one batch must cut it clearly
    assert np.mean(losses[-8:]) < 0.8 * np.mean(losses[:8]), losses


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("solver", VP_SOLVERS)
def test_act_shape_and_bounds_for_every_solver(name: str, solver: str) -> None:
    module = build(name).eval()
    obs = np.random.default_rng(0).uniform(0, 512, (3, module.obs_steps, OBS_DIM))
    actions = module.act(obs, solver=solver, steps=3, generator=torch.Generator().manual_seed(0))
    assert actions.shape == (3, module.action_steps, ACT_DIM)
    assert torch.isfinite(actions).all()
    assert actions.min() >= LOW and actions.max() <= HIGH


def test_diffusion_bc_defaults_follow_the_paper() -> None:
    module = DiffusionBC(OBS_DIM, ACT_DIM, network_params=dict(emb_dim=8, hidden_dim=16))
    assert (module.horizon, module.obs_steps, module.action_steps) == (2, 2, 1)
    assert module.sampling_defaults["steps"] == 50 and module.sampling_defaults["diffusion_x_steps"] == 8
    assert module.network == "Pearce_MLP"


@pytest.mark.parametrize("name", ["dp-Chi_UNet1d", "dbc-Pearce_MLP"])
def test_export_reload_gives_identical_actions(name: str, tmp_path) -> None:
    module = build(name).eval()
    for p in module.parameters():  # move away from the initialisation, so a wrong reload would show
        p.data.add_(0.01 * torch.randn_like(p))
    folder = save_export(module, tmp_path / "export")
    loaded = load_export(folder)
    obs = np.random.default_rng(0).uniform(0, 512, (4, module.obs_steps, OBS_DIM))
    for solver in ("ddpm", "ddim"):
        a = module.make_agent(seed=3, solver=solver, steps=4).act(obs)
        b = loaded.make_agent(seed=3, solver=solver, steps=4).act(obs)
        assert np.array_equal(a, b)
    assert loaded.config_params() == module.config_params()


def test_agent_sampling_options_are_checked() -> None:
    module = build("dp-Chi_UNet1d")
    with pytest.raises(ValueError, match="stepz"):
        module.make_agent(stepz=3)
    with pytest.raises(ValueError, match="unknown solver"):
        module.act(np.zeros((1, 2, OBS_DIM)), solver="euler")
    with pytest.raises(ValueError, match="observations must be"):
        module.act(np.zeros((1, 3, OBS_DIM)))


def test_network_that_does_not_fit_the_horizon_is_rejected() -> None:
    with pytest.raises(ValueError, match="divisible by 4"):
        DiffusionPolicy(OBS_DIM, ACT_DIM, horizon=10, network="Chi_UNet1d")
    with pytest.raises(ValueError, match="not a policy denoiser"):
        DiffusionPolicy(OBS_DIM, ACT_DIM, network="Janner")
    with pytest.raises(ValueError, match="executed rows"):
        DiffusionPolicy(OBS_DIM, ACT_DIM, horizon=8, action_steps=8)


def test_image_observations_train_and_act() -> None:
    torch.manual_seed(0)
    encoder = dict(embed_dim=16, feature_dim=8, crop_shape=[12, 12], widths=[4, 8], blocks=[1, 1], num_keypoints=4)
    module = DiffusionPolicy(2, ACT_DIM, horizon=8, action_steps=4, obs_type="image", obs_encoder=encoder,
                             network_params=dict(model_dim=8, emb_dim=8, dim_mult=[1, 2]),
                             diffusion={"discrete_steps": 20})
    rng = np.random.default_rng(0)
    module.fit_normalizers(_Rows(rng.uniform(0, 512, (100, 2)), rng.uniform(LOW, HIGH, (100, ACT_DIM))))
    g = torch.Generator().manual_seed(0)
    image = torch.randint(0, 256, (4, 2, 1, 3, 16, 16), generator=g, dtype=torch.uint8)
    data = {"obs": {"image": image, "lowdim": torch.rand(4, 2, 2, generator=g) * 512},
            "action": torch.rand(4, 8, ACT_DIM, generator=g) * 512}
    loss = module.compute_loss(data)
    loss.backward()
    assert torch.isfinite(loss) and module.model.condition_encoder.images is not None
    module.eval()
    # the environment's layout: (B, To, 3, h, w) images and agent_pos; classifier-free guidance batches dicts too
    obs = {"image": image[:, :, 0].numpy(), "agent_pos": data["obs"]["lowdim"].numpy()}
    for w_cfg in (1.0, 1.5):
        actions = module.act(obs, solver="ddim", steps=2, w_cfg=w_cfg)
        assert actions.shape == (4, 4, ACT_DIM) and actions.min() >= LOW and actions.max() <= HIGH


def test_relative_actions_are_offsets_from_the_current_observation() -> None:
    # every action is the agent position (obs columns 0, 1) plus (5, -3) +- 0.01, and the window is
    # one step: the offsets' min-max range is that narrow, and sampled actions are clipped to it, so
    # whatever the untrained network samples, act() must return position + (5, -3) within 0.01
    rng = np.random.default_rng(0)
    obs = rng.uniform(0, 512, (400, OBS_DIM))
    action = obs[:, :ACT_DIM] + np.array([5.0, -3.0]) + rng.uniform(-0.01, 0.01, (400, ACT_DIM))
    module = DiffusionBC(OBS_DIM, ACT_DIM, horizon=1, obs_steps=1, action_steps=1, network="Pearce_MLP",
                         network_params=dict(emb_dim=8, hidden_dim=32), diffusion={"discrete_steps": 20},
                         relative_action=[0, 1])
    module.fit_normalizers(_Rows(obs, action))
    history = torch.as_tensor(rng.uniform(0, 512, (6, 1, OBS_DIM)), dtype=torch.float32)
    acts = module.act(history, solver="ddim", steps=3)[:, 0]
    assert torch.allclose(acts, history[:, -1, :ACT_DIM] + torch.tensor([5.0, -3.0]), atol=0.011)
    loss = module.compute_loss({"obs": history, "action": history[:, -1:, :ACT_DIM] + 1.0})
    assert torch.isfinite(loss)
    with pytest.raises(ValueError, match="relative_action must name 2"):
        DiffusionBC(OBS_DIM, ACT_DIM, relative_action=[0])
