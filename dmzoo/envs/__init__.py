"""Environments and evaluation: task registry, gymnasium wrappers, vectorised seeded rollouts, scores.

Public API::

    from dmzoo.envs import evaluate, get_task, list_tasks, Agent
    result = evaluate(agent, "pusht-keypoints", episodes=50, num_envs=4, seed=0,
                      n_obs_steps=2, n_action_steps=8)
    result.summary["score"], result.summary["score_ci_low"], result.records[0]

``agent`` follows :class:`dmzoo.envs.agent.Agent` (batched ``act(obs)``, optional ``reset(mask)``).
Simulators are imported only when a task's environment is built.
"""

from dmzoo.envs.agent import Agent, RandomAgent, resolve_agent
from dmzoo.envs.evaluate import EvalResult, episode_seed, evaluate, make_eval_env
from dmzoo.envs.registry import Task, get_task, list_tasks, register_task
from dmzoo.envs.scores import D4RL_REFERENCE_SCORES, EpisodeRecord, d4rl_normalized_score
from dmzoo.envs.stats import summarize_scores
from dmzoo.envs.wrappers import ActionChunk, EpisodeStatistics, ObservationHistory, UnnormalizeAction

__all__ = [
    "Agent", "RandomAgent", "resolve_agent", "EvalResult", "episode_seed", "evaluate", "make_eval_env",
    "EpisodeMetrics", "Task", "get_task", "list_tasks", "register_task", "D4RL_REFERENCE_SCORES",
    "EpisodeRecord", "d4rl_normalized_score", "summarize_scores", "ActionChunk", "EpisodeStatistics",
    "ObservationHistory", "UnnormalizeAction",
]


def __getattr__(name: str):
    # EpisodeMetrics pulls in torchmetrics (seconds to import); load it only when asked for.
    if name == "EpisodeMetrics":
        from dmzoo.envs.metrics import EpisodeMetrics

        return EpisodeMetrics
    raise AttributeError(f"module 'dmzoo.envs' has no attribute {name!r}")
