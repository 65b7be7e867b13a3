"""The task registry: what an evaluation needs to know about a task, by name.

A :class:`Task` names its environment factory, the observation / action shapes a model is built
for (``shape_meta``, the same layout the datasets use), the default dataset, the episode length and
the score. Tasks whose simulator is an optional extra declare the modules they need in
``requires``; :func:`list_tasks` still lists them and :meth:`Task.available` says whether they run.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from dmzoo.envs.scores import EpisodeRecord, ScoreFn

# factory(render_mode, max_episode_steps) -> a gymnasium env whose episodes are cut at
# max_episode_steps by gymnasium's TimeLimit (truncation, never termination).
EnvFactory = Callable[[str | None, int], gym.Env]
# step_metrics(info) -> per-step scalar metrics; the episode record keeps the maximum of each.
StepMetrics = Callable[[dict[str, Any]], dict[str, float]]


def _no_metrics(info: dict[str, Any]) -> dict[str, float]:
    return {}


@dataclass(frozen=True)
class Task:
    """A registered evaluation task.

    Attributes:
        name: registry key, e.g. ``"hopper"`` or ``"pusht-image"``.
        factory: builds one environment (see :data:`EnvFactory`).
        max_episode_steps: default episode length in environment steps.
        shape_meta: ``{"obs": {key: {"shape": [...], "type": "low_dim" | "rgb"}}, "action":
            {"shape": [...]}}``. A task whose observation is a single array has the one key ``"obs"``.
        dataset: name of the default training dataset.
        score: maps an :class:`EpisodeRecord` to the task's score.
        score_name: what the score means, for tables and model cards.
        step_metrics: extracts per-step metrics (and ``"success"`` as 0/1) from ``info``.
        requires: modules that must be importable for the task to run.
        description: one line for ``dmzoo tasks``.
    """

    name: str
    factory: EnvFactory
    max_episode_steps: int
    shape_meta: dict[str, Any]
    dataset: str
    score: ScoreFn
    score_name: str
    step_metrics: StepMetrics = _no_metrics
    requires: tuple[str, ...] = ()
    description: str = ""
    tags: tuple[str, ...] = field(default_factory=tuple)

    def available(self) -> tuple[bool, str]:
        """Whether every module in ``requires`` is importable, and if not, which one is missing."""
        for module in self.requires:
            if importlib.util.find_spec(module) is None:
                return False, f"task {self.name!r} needs the optional module {module!r} (not installed)"
        return True, ""

    def make_env(self, render_mode: str | None = None, max_episode_steps: int | None = None) -> gym.Env:
        """Build one environment of this task (episodes truncated at ``max_episode_steps``)."""
        ok, why = self.available()
        if not ok:
            raise ModuleNotFoundError(why)
        steps = self.max_episode_steps if max_episode_steps is None else int(max_episode_steps)
        if steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {steps}")
        return self.factory(render_mode, steps)

    def spaces(self) -> tuple[gym.Space, gym.Space]:
        """The env's ``(observation_space, action_space)``, read from a freshly built env."""
        env = self.make_env(max_episode_steps=1)
        try:
            return env.observation_space, env.action_space
        finally:
            env.close()

    def score_episode(self, record: EpisodeRecord) -> float:
        """The task's score of a finished episode."""
        return float(self.score(record))

    @property
    def array_obs(self) -> bool:
        """True when the observation is one array (``shape_meta["obs"]`` has the single key ``"obs"``)."""
        return list(self.shape_meta["obs"]) == ["obs"]

    @property
    def obs_keys(self) -> list[str]:
        return list(self.shape_meta["obs"])

    @property
    def action_shape(self) -> tuple[int, ...]:
        return tuple(self.shape_meta["action"]["shape"])


_REGISTRY: dict[str, Task] = {}


def register_task(task: Task, overwrite: bool = False) -> Task:
    """Add ``task`` to the registry (refusing to replace an existing name unless ``overwrite``)."""
    if not overwrite and task.name in _REGISTRY:
        raise ValueError(f"task {task.name!r} is already registered")
    _REGISTRY[task.name] = task
    return task


def unregister_task(name: str) -> None:
    """Remove a task (used by tests that register throw-away tasks)."""
    _REGISTRY.pop(name, None)


def _ensure_builtin() -> None:
    # The built-in tasks register themselves on import; importing here keeps registry.py free of
    # simulator imports (each task module imports its simulator lazily inside the factory).
    from dmzoo.envs import tasks  # noqa: F401


def get_task(name: str | Task) -> Task:
    """Look a task up by name (a :class:`Task` is returned unchanged)."""
    if isinstance(name, Task):
        return name
    _ensure_builtin()
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; registered tasks: {', '.join(sorted(_REGISTRY))}") from None


def list_tasks() -> list[Task]:
    """All registered tasks, sorted by name."""
    _ensure_builtin()
    return [_REGISTRY[k] for k in sorted(_REGISTRY)]
