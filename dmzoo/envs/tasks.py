"""Imports every module that registers built-in tasks (simulators are imported lazily by each factory)."""

from dmzoo.envs import locomotion, pusht, robosuite_tasks, robotics  # noqa: F401
