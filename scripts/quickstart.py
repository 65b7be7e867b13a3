"""``make quickstart``: the whole platform on the CPU in a few minutes.

1. makes a small PushT dataset with the scripted expert (gym-pusht's real simulator),
2. trains a small Diffusion Policy (Chi_UNet1d) on it with Lightning (progress bar on),
3. evaluates the EMA model by rollouts with two solvers from the one checkpoint,
4. prints a results table.

Everything goes under ``runs/quickstart/`` (``--out`` changes it); re-running reuses the dataset.
The run is deliberately short (1 500 gradient steps, ~6 minutes in all on a busy 2-core CPU, where
it scored about 0.3-0.4 on 10 episodes), so expect a policy that has learned
to approach and push the block, not an expert: ``docs/results.md`` has the longer runs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="dmzoo quickstart: data -> training -> rollouts -> table")
    p.add_argument("--out", default="runs/quickstart", help="folder for the dataset and the run")
    p.add_argument("--episodes", type=int, default=30, help="expert demonstrations to generate")
    p.add_argument("--steps", type=int, default=1500, help="gradient steps")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--threads", type=int, default=1, help="torch threads; 1 is fastest for this small network")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    out = Path(args.out).absolute()
    out.mkdir(parents=True, exist_ok=True)

    from dmzoo.data.generate.pusht import generate_pusht
    from dmzoo.envs import evaluate
    from dmzoo.envs.cli import format_table
    from dmzoo.train import compose_config, train

    t0 = time.perf_counter()
    data = out / "pusht_state.zarr"
    print(f"[1/4] PushT expert demonstrations -> {data}", flush=True)
    if not data.exists():
        generate_pusht(data, episodes=args.episodes, obs_type="state")
    t_data = time.perf_counter() - t0

    print(f"[2/4] training a small Diffusion Policy for {args.steps} steps", flush=True)
    cfg = compose_config([
        "algo=dp", "net=chi_unet1d_small", "task=pusht", f"task.dataset={data}", "algo.batch_size=128",
        "algo.optimizer.lr=1e-3", "algo.optimizer.warmup_steps=50", f"trainer.max_steps={args.steps}",
        "trainer.log_every_n_steps=25", "callbacks.rollout=null", f"callbacks.checkpoint.every_n_train_steps={args.steps}",
        f"torch_threads={args.threads}", f"run_dir={out / 'run'}",
    ])
    result = train(cfg)
    t_train = result.train_time_s

    print("[3/4] rollouts of the EMA model with two solvers", flush=True)
    rows = []
    for solver, steps in (("ddpm", 5), ("ddim", 5)):
        agent = result.module.make_agent(seed=0, solver=solver, steps=steps)
        r = evaluate(agent, "pusht", episodes=args.eval_episodes, num_envs=min(10, args.eval_episodes), seed=0,
                     progress=True)
        s = r.summary
        rows.append([solver, str(steps), f"{s['score']:.3f} +- {s['score_stderr']:.3f}", f"{s['success_rate']:.2f}",
                     f"{s['latency_ms']:.1f}"])

    print("[4/4] results (PushT score = max clip(coverage / 0.95, 0, 1); mean +- standard error)\n")
    print(format_table(rows, ["solver", "steps", f"score ({args.eval_episodes} episodes)", "success", "ms/act"]))
    print(f"\ndata {t_data:.0f} s, training {t_train:.0f} s ({args.steps} steps), total "
          f"{time.perf_counter() - t0:.0f} s; model: {result.export_dir}")
    print(f"re-evaluate with any solver: dmzoo eval model={result.run_dir} solver=dpmsolver++2m steps=10 episodes=50")
    return 0


if __name__ == "__main__":
    sys.exit(main())
