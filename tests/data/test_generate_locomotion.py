"""ARS search and the D4RL-style locomotion generator on gymnasium's MuJoCo Hopper."""

import numpy as np
import pytest

pytest.importorskip("mujoco")

from dmzoo.data.generate.ars import (ARSConfig, LinearPolicy, RunningStat, load_snapshots, rollout,  # noqa: E402
                                     save_snapshots, train_ars)
from dmzoo.data.generate.locomotion import (D4RL_REF_RETURNS, d4rl_normalized_score,  # noqa: E402
                                            generate_locomotion, make_locomotion_env)

TINY = ARSConfig(n_directions=2, top=1, horizon=60)


def test_d4rl_normalisation_uses_reference_returns():
    lo, hi = D4RL_REF_RETURNS["hopper"]
    assert (lo, hi) == (-20.272305, 3234.3)  # d4rl/infos.py
    np.testing.assert_allclose(d4rl_normalized_score("hopper", [lo, hi, (lo + hi) / 2]), [0.0, 100.0, 50.0])
    with pytest.raises(ValueError, match="hopper"):
        d4rl_normalized_score("pong", 1.0)


def test_running_stat_matches_numpy():
    x = np.random.default_rng(0).normal(3.0, 2.0, size=(500, 4))
    stat = RunningStat(4)
    for part in np.array_split(x, 7):
        stat.push_batch(part)
    np.testing.assert_allclose(stat.mean, x.mean(0))
    np.testing.assert_allclose(stat.std, x.std(0, ddof=1))


def test_rollout_layout_and_time_limit():
    env = make_locomotion_env("hopper")
    zero = LinearPolicy(np.zeros((3, 11)), np.zeros(11), np.ones(11))
    ro = rollout(env, zero, seed=0, horizon=25)
    # A zero action keeps Hopper standing for 25 steps: the episode is cut by the limit.
    assert len(ro.reward) == 25 and ro.truncated[-1] and not ro.terminal.any()
    np.testing.assert_array_equal(ro.next_obs[:-1], ro.obs[1:])


def test_ars_is_deterministic_and_snapshots_round_trip(tmp_path):
    env = make_locomotion_env("hopper")
    a = train_ars(env, 3, seed=2, config=TINY)
    b = train_ars(env, 3, seed=2, config=TINY, record_rollouts=True)
    for sa, sb in zip(a.snapshots, b.snapshots):
        np.testing.assert_array_equal(sa.policy.weights, sb.policy.weights)
    # 3 iterations x 2 directions x 2 signs rollouts were recorded.
    assert len(b.replay) == 12 and sum(len(r.reward) for _, r in b.replay) == b.snapshots[-1].env_steps
    save_snapshots(str(tmp_path / "s.npz"), a.snapshots)
    loaded = load_snapshots(str(tmp_path / "s.npz"))
    np.testing.assert_array_equal(loaded[-1].policy.obs_std, a.snapshots[-1].policy.obs_std)
    assert [s.eval_return for s in loaded] == [s.eval_return for s in a.snapshots]


@pytest.mark.parametrize("kind", ["medium", "medium_replay"])
def test_short_generation_gives_valid_store_with_matching_card(tmp_path, kind):
    store = generate_locomotion(tmp_path / f"{kind}.zarr", env="hopper", kind=kind, seed=0,
                                steps=200 if kind == "medium" else 10**6,  # the replay is capped only by its search
                                ars_iterations=4, ars_config=TINY, policy_cache=tmp_path / "ars.npz",
                                progress=False)
    data, card = store.load_memory(), store.card
    ends = store.episode_ends
    starts = np.concatenate([[0], ends[:-1]])
    returns = np.add.reduceat(data["reward"].astype(np.float64), starts)
    assert card["steps"] == store.num_steps >= (200 if kind == "medium" else 12)
    assert card["episodes"] == store.num_episodes
    assert card["return_mean"] == pytest.approx(returns.mean(), rel=1e-5)
    assert card["normalized_score_mean"] == pytest.approx(d4rl_normalized_score("hopper", returns).mean(), rel=1e-5)
    assert data["obs"].shape[1] == 11 and data["action"].shape[1] == 3 and data["next_obs"].shape[1] == 11
    # Every episode ends exactly once: by falling (terminal) or by the 60-step horizon (truncated).
    last = np.zeros(len(data["reward"]), dtype=bool)
    last[ends - 1] = True
    np.testing.assert_array_equal(data["terminal"] | data["truncated"], last)
    assert np.all(np.diff(ends, prepend=0) <= 60)
    if kind == "medium_replay":
        # All search rollouts up to the chosen iteration (4 per iteration with 2 directions).
        assert store.num_episodes == 4 * (card["ars_snapshot_iteration"] + 1)


def test_stalled_search_stops_and_is_restarted_with_the_next_seed(tmp_path):
    from dmzoo.data.generate.locomotion import train_or_load_policies

    env = make_locomotion_env("hopper")
    stalled = train_ars(env, 50, seed=0, config=TINY, stall_iterations=2, stall_return=1e9)
    assert len(stalled.snapshots) == 2
    snaps = train_or_load_policies("hopper", tmp_path / "c.npz", seed=0, iterations=3, cpu_budget_s=600,
                                   target_return=1e9, config=TINY, restarts=1, stall_iterations=2, progress=False)
    # Both runs stall (nothing reaches 3e8); the kept one is either seed 0 or 1 and is cached.
    assert snaps[0].search_seed in (0, 1) and (tmp_path / "c.npz").exists()
    assert load_snapshots(str(tmp_path / "c.npz"))[0].search_seed == snaps[0].search_seed


def test_reference_returns_agree_with_the_evaluation_scores():
    from dmzoo.envs.scores import D4RL_REFERENCE_SCORES

    for env, refs in D4RL_REF_RETURNS.items():
        assert D4RL_REFERENCE_SCORES[env] == refs
