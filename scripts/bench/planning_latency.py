"""Planning latency per decision: DiffuserLite against Diffuser, measured in the same run.

Both planners are built from their configs for one task (``configs/algo/diffuser.yaml`` with
``net/diffuser_default.yaml``: Janner_UNet1d over 32-step [state, action] plans, 64 candidates,
20 DDPM steps; ``configs/algo/diffuser_lite.yaml``: three rectified-flow DiT1d levels, 16 coarse
candidates, 3 Euler steps per level), or loaded from exports (``--diffuser DIR``, ``--lite DIR``),
and each decision is one ``act()`` on a batch of observations (one environment by default).
Diffuser is also timed with its warm start (paper 4.2) and DiffuserLite at one step per level.

Blocks of decisions of every configuration alternate, and each number is the fastest of
``--repeats`` blocks. Times are this thread's CPU time (torch runs on one thread), so other
processes on a shared machine do not inflate one configuration more than another. The ratios are
Diffuser's time over each configuration's; the last line is ``planning_speedup: <x>``, Diffuser
at its paper settings over DiffuserLite at its config's.

    python scripts/bench/planning_latency.py [--task pointmaze-umaze] [--batch 1] [--repeats 5]
        [--diffuser EXPORT_DIR | --diffuser-overrides experiment=...] [--lite EXPORT_DIR |
         --lite-overrides experiment=...] [--quick]
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
import torch


def build(algo: str, task: str, overrides: list[str]) -> Any:
    """An untrained planner from the training configs (latency does not depend on the weights)."""
    from omegaconf import OmegaConf

    from dmzoo.train import build_module, compose_config

    cfg = OmegaConf.to_container(compose_config([f"algo={algo}", *overrides]), resolve=True)
    cfg["task"]["name"] = task
    return build_module(cfg).eval()


def load(path: str | None, algo: str, task: str, overrides: list[str]) -> Any:
    if path is None:
        return build(algo, task, overrides)
    from dmzoo.algos import load_export

    return load_export(path)


def time_blocks(configs: dict[str, Any], decisions: int, repeats: int) -> dict[str, float]:
    """Seconds of thread CPU time per decision of every ``name -> act()`` callable, in alternating blocks."""
    for fn in configs.values():
        fn()  # warm-up
    best = {name: float("inf") for name in configs}
    for _ in range(repeats):
        for name, fn in configs.items():
            start = time.thread_time()
            for _ in range(decisions):
                fn()
            best[name] = min(best[name], (time.thread_time() - start) / decisions)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="pointmaze-umaze")
    parser.add_argument("--batch", type=int, default=1, help="observations per decision (parallel environments)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--decisions", type=int, default=5, help="decisions per timed block")
    parser.add_argument("--diffuser", default=None, help="a Diffuser export folder (default: built from configs)")
    parser.add_argument("--lite", default=None, help="a DiffuserLite export folder (default: built from configs)")
    parser.add_argument("--diffuser-overrides", nargs="*", default=[],
                        help="config overrides of the built Diffuser, e.g. experiment=diffuser_pointmaze_umaze_cpu")
    parser.add_argument("--lite-overrides", nargs="*", default=[],
                        help="config overrides of the built DiffuserLite, e.g. experiment=diffuser_lite_pointmaze_umaze_cpu")
    parser.add_argument("--quick", action="store_true", help="2 repeats of 2 decisions (a smoke run)")
    args = parser.parse_args()
    if args.quick:
        args.repeats, args.decisions = 2, 2
    torch.set_num_threads(1)
    torch.manual_seed(0)
    diffuser = load(args.diffuser, "diffuser", args.task, args.diffuser_overrides)
    lite = load(args.lite, "diffuser_lite", args.task, args.lite_overrides)
    rng = np.random.default_rng(0)
    obs = torch.as_tensor(rng.normal(size=(args.batch, diffuser.obs_dim)), dtype=torch.float32)
    if lite.obs_dim != diffuser.obs_dim:
        raise ValueError(f"the planners take observations of {diffuser.obs_dim} and {lite.obs_dim} numbers; "
                         "give exports of the same task")
    d_agent = diffuser.make_agent(seed=0)
    d_warm = diffuser.make_agent(seed=0, warm_start=True)
    d_warm.act(obs)  # a previous plan to start from
    l_agent = lite.make_agent(seed=0)
    l_one = lite.make_agent(seed=0, steps=1)
    d_opts, l_opts = diffuser.sampling_defaults, lite.sampling_defaults
    names = {
        f"diffuser ({d_opts['candidates']} cand x {d_opts['steps']} {d_opts['solver']} steps, H={diffuser.horizon}, "
        f"w_cg={d_opts['w_cg']})":
            lambda: d_agent.act(obs),
        f"diffuser warm start ({d_opts['warm_start_steps']} steps from level {d_opts['warm_start_level']})":
            lambda: d_warm.act(obs),
        f"diffuser_lite ({len(lite.points)} levels {lite.points}, {l_opts['candidates']} cand x {l_opts['steps']} "
        f"euler steps, {lite.plan_steps}-step plan)": lambda: l_agent.act(obs),
        "diffuser_lite (1 euler step per level)": lambda: l_one.act(obs),
    }
    times = time_blocks(names, args.decisions, args.repeats)
    base = times[next(iter(names))]
    print(f"planning latency per decision, task {args.task}, batch {args.batch}, thread CPU time, "
          f"best of {args.repeats} x {args.decisions}")
    for name, sec in times.items():
        print(f"  {name:<90s} {sec * 1e3:9.2f} ms   x{base / sec:6.2f}")
    lite_name = [n for n in names if n.startswith("diffuser_lite (")][0]
    print(f"planning_speedup: {base / times[lite_name]:.2f}")


if __name__ == "__main__":
    main()
