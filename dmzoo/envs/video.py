"""Recording evaluation episodes as GIF (or MP4 when imageio's ffmpeg plugin is installed).

gymnasium's ``RecordVideo`` needs moviepy, which is not a dependency here; imageio (dev / sim
extra) writes both formats. Files are written under a temporary name and renamed, so a crash never
leaves a half-written video behind under the final name.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np


class EpisodeVideo(gym.Wrapper):
    """Saves the frames of the first ``max_episodes`` episodes to ``directory``.

    Each file is named ``{prefix}_seed{seed}.{fmt}`` by the seed the episode was reset with, which
    the evaluation derives from the episode index, so a video can be matched to its record.
    The wrapped env must render ``rgb_array`` frames.
    """

    def __init__(
        self,
        env: gym.Env,
        directory: str | os.PathLike[str],
        prefix: str = "episode",
        max_episodes: int = 1,
        fps: int | None = None,
        fmt: str = "gif",
    ) -> None:
        super().__init__(env)
        if fmt not in ("gif", "mp4"):
            raise ValueError(f"video format must be 'gif' or 'mp4', got {fmt!r}")
        if env.render_mode != "rgb_array":
            raise ValueError(f"EpisodeVideo needs an env with render_mode='rgb_array', got {env.render_mode!r}")
        self.directory = Path(directory)
        # default to the env's own control rate, so the video plays in real time
        fps = fps if fps is not None else env.metadata.get("render_fps") or 10
        self.prefix, self.max_episodes, self.fps, self.fmt = prefix, int(max_episodes), int(fps), fmt
        self.saved: list[Path] = []
        self._frames: list[np.ndarray] | None = None
        self._seed: int | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._seed = seed
        self._frames = [] if len(self.saved) < self.max_episodes else None
        self._capture()
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._capture()
        if (terminated or truncated) and self._frames:
            self._write()
        return obs, reward, terminated, truncated, info

    def _capture(self) -> None:
        if self._frames is not None:
            frame = self.env.render()
            if frame is not None:
                self._frames.append(np.asarray(frame, dtype=np.uint8))

    def _write(self) -> None:
        import imageio.v2 as imageio

        self.directory.mkdir(parents=True, exist_ok=True)
        name = f"{self.prefix}_seed{self._seed if self._seed is not None else 'none'}.{self.fmt}"
        final = self.directory / name
        tmp = self.directory / f".{name}.tmp.{self.fmt}"
        frames, self._frames = self._frames or [], None
        if self.fmt == "gif":
            imageio.mimsave(tmp, frames, duration=1000.0 / self.fps, loop=0)
        else:
            imageio.mimsave(tmp, frames, fps=self.fps)
        os.replace(tmp, final)
        self.saved.append(final)
