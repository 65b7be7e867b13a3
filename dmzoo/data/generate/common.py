"""Shared machinery of the dataset generators: resumable writing, progress, and the data card.

Every generator produces episode ``i`` from its own seed ``seed + i``, so an interrupted run that
is resumed writes exactly the episodes an uninterrupted run would have. The card's statistics are
computed from what the store holds once writing is done (never from running counters), so they
always describe the data.
"""

from __future__ import annotations

import platform
import shlex
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from dmzoo.data.store import EpisodeStore

Episode = dict[str, np.ndarray]


def command_line() -> str:
    """The command that started this process, for a store's provenance attributes."""
    return " ".join(shlex.quote(a) for a in [Path(sys.argv[0]).name, *sys.argv[1:]])


def episode_statistics(store: EpisodeStore, success_key: str | None = "info/success") -> dict[str, Any]:
    """Episodes, steps, return and success statistics of a store, computed from its arrays.

    An episode counts as a success when ``success_key`` is true at any of its steps. Returns are
    undiscounted sums of ``reward`` over each episode.
    """
    ends = store.episode_ends
    starts = np.concatenate([[0], ends[:-1]])
    reward = np.asarray(store.array("reward")[:], dtype=np.float64)
    returns = np.add.reduceat(reward, starts) if len(ends) else np.zeros(0)
    lengths = ends - starts
    stats: dict[str, Any] = {
        "episodes": int(len(ends)),
        "steps": int(ends[-1]) if len(ends) else 0,
        "episode_length_mean": float(lengths.mean()),
        "episode_length_min": int(lengths.min()),
        "episode_length_max": int(lengths.max()),
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "return_min": float(returns.min()),
        "return_max": float(returns.max()),
        "terminals": int(np.asarray(store.array("terminal")[:]).sum()),
        "truncations": int(np.asarray(store.array("truncated")[:]).sum()),
    }
    if success_key is not None and success_key in store.keys:
        flags = np.asarray(store.array(success_key)[:]).astype(bool)
        per_episode = np.logical_or.reduceat(flags, starts)
        stats["success_rate"] = float(per_episode.mean())
    return stats


def write_dataset(
    out: str | Path,
    make_episode: Callable[[int], Episode],
    *,
    episodes: int,
    attrs: Mapping[str, Any],
    card: Mapping[str, Any],
    card_extra: Callable[[EpisodeStore], Mapping[str, Any]] | None = None,
    resume: bool = True,
    overwrite: bool = False,
    success_key: str | None = "info/success",
    desc: str = "episodes",
    progress: bool = True,
    stop_after_steps: int | None = None,
) -> EpisodeStore:
    """Write ``episodes`` episodes from ``make_episode(i)`` into a new store at ``out``.

    ``resume=True`` continues a partial store left by an interrupted run from its next episode.
    ``stop_after_steps`` ends early once the store holds that many steps (for step-budgeted
    datasets such as the locomotion ones; ``episodes`` is then an upper bound). The data card is
    ``card`` plus the measured statistics, ``card_extra(store)`` and the wall time of this run.
    Returns the finished store, opened read-only.
    """
    out = Path(out)
    if episodes <= 0:
        raise ValueError(f"episodes must be a positive integer, got {episodes}")
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} already exists (pass overwrite=True / --overwrite to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    attrs = {"command": command_line(), "python": platform.python_version(), **attrs}
    t0 = time.perf_counter()
    with EpisodeStore.create(out, attrs=attrs, resume=resume, overwrite=overwrite) as store:
        first = store.num_episodes
        # A step-budgeted run counts steps, an episode-budgeted one episodes.
        by_steps = stop_after_steps is not None
        bar = tqdm(total=stop_after_steps if by_steps else episodes, initial=store.num_steps if by_steps else first,
                   desc=desc, unit="step" if by_steps else "ep", disable=not progress, dynamic_ncols=True,
                   mininterval=2.0)
        try:
            for i in range(first, episodes):
                if by_steps and store.num_steps >= stop_after_steps:
                    break
                ep = make_episode(i)
                store.append_episode(ep)
                if by_steps:
                    bar.update(len(ep["reward"]))
                    bar.set_postfix(episodes=i + 1)
                else:
                    bar.update(1)
                    bar.set_postfix(steps=store.num_steps)
        finally:
            bar.close()
        wall = time.perf_counter() - t0
        full_card = {**card, **episode_statistics(store, success_key)}
        if card_extra is not None:
            full_card.update(card_extra(store))
        full_card.update({"wall_time_s": round(wall, 2), "resumed_from_episode": int(first)})
        store.set_card(full_card)
    return EpisodeStore.open(out)

