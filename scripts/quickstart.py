"""``make quickstart``: the whole platform on the CPU in under 10 minutes, starting from the zoo.

1. loads the Diffusion Policy shipped in ``zoo_cards/`` (offline, sha256-verified) and evaluates it
   on PushT with two solvers from the same checkpoint,
2. makes a small PushT dataset with the scripted expert (gym-pusht's real simulator),
3. trains a small Diffusion Policy (Chi_UNet1d) on it with Lightning (progress bar on),
4. evaluates the fresh EMA model by rollouts with the same two solvers and prints one table,
5. publishes the fresh run to the local zoo (``$DMZOO_HOME``) and prints its model card.

Everything goes under ``runs/quickstart/`` (``--out`` changes it); re-running reuses the dataset.
The training run is deliberately short (1 500 gradient steps; ~6 minutes in all on a busy 2-core
CPU, where it scored about 0.3-0.4 on 10 episodes), so expect a policy that has learned to approach
and push the block, not an expert: the shipped entry and ``docs/results.md`` have the longer runs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import torch

SHIPPED_POLICY = "pusht-diffusion-policy"
SOLVERS = (("ddpm", 5), ("ddim", 5))


def _rollouts(agent_of: Any, episodes: int, label: str) -> list[list[str]]:
    """Table rows of ``label`` evaluated with every solver of SOLVERS on the same seeds."""
    from dmzoo.envs import evaluate

    rows = []
    for solver, steps in SOLVERS:
        s = evaluate(agent_of(solver, steps), "pusht", episodes=episodes, num_envs=min(10, episodes), seed=0,
                     progress=True).summary
        rows.append([label, solver, str(steps), f"{s['score']:.3f} +- {s['score_stderr']:.3f}",
                     f"{s['success_rate']:.2f}", f"{s['latency_ms']:.1f}"])
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="dmzoo quickstart: zoo -> data -> training -> rollouts -> zoo")
    p.add_argument("--out", default="runs/quickstart", help="folder for the dataset and the run")
    p.add_argument("--episodes", type=int, default=30, help="expert demonstrations to generate")
    p.add_argument("--steps", type=int, default=1500, help="gradient steps")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--threads", type=int, default=1, help="torch threads; 1 is fastest for this small network")
    p.add_argument("--name", default="quickstart-dp-pusht", help="local zoo name the fresh run is published as")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    out = Path(args.out).absolute()
    out.mkdir(parents=True, exist_ok=True)

    import dmzoo.zoo as zoo
    from dmzoo.data.generate.pusht import generate_pusht
    from dmzoo.envs.cli import format_table
    from dmzoo.train import compose_config, train

    t0 = time.perf_counter()
    print(f"[1/5] {SHIPPED_POLICY} from the zoo, evaluated with two solvers", flush=True)
    shipped = zoo.load(SHIPPED_POLICY)
    entry = shipped.zoo_entry
    print(f"      {entry['algorithm']} on {entry['task']}, revision {entry['revision']} ({entry['source']}); "
          f"card score {entry['score']:.3f}", flush=True)
    rows = _rollouts(lambda solver, steps: shipped.make_agent(seed=0, solver=solver, steps=steps),
                     args.eval_episodes, f"zoo: {SHIPPED_POLICY}")

    data = out / "pusht_state.zarr"
    print(f"[2/5] PushT expert demonstrations -> {data}", flush=True)
    t_data = time.perf_counter()
    if not data.exists():
        generate_pusht(data, episodes=args.episodes, obs_type="state")
    t_data = time.perf_counter() - t_data

    print(f"[3/5] training a small Diffusion Policy for {args.steps} steps", flush=True)
    overrides = [
        "algo=dp", "net=chi_unet1d_small", "task=pusht", f"task.dataset={data}", "algo.batch_size=128",
        "algo.optimizer.lr=1e-3", "algo.optimizer.warmup_steps=50", f"trainer.max_steps={args.steps}",
        "trainer.log_every_n_steps=25", "callbacks.rollout=null", f"callbacks.checkpoint.every_n_train_steps={args.steps}",
        f"torch_threads={args.threads}", f"run_dir={out / 'run'}",
    ]
    result = train(compose_config(overrides))

    print("[4/5] rollouts of the fresh EMA model with the same two solvers", flush=True)
    rows += _rollouts(lambda solver, steps: result.module.make_agent(seed=0, solver=solver, steps=steps),
                      args.eval_episodes, f"fresh: {args.steps} steps")
    print("\nPushT score = max clip(coverage / 0.95, 0, 1) over the episode; mean +- standard error\n")
    print(format_table(rows, ["model", "solver", "steps", f"score ({args.eval_episodes} episodes)", "success",
                              "ms/act"]))
    print(f"\ndata {t_data:.0f} s, training {result.train_time_s:.0f} s ({args.steps} steps)")

    print(f"[5/5] publishing the fresh run to the local zoo as {args.name}", flush=True)
    ref = zoo.publish(result.run_dir, args.name, training_command="make quickstart (dmzoo train " +
                      " ".join(o for o in overrides if not o.startswith(("run_dir", "task.dataset"))) + ")")
    print(f"      {ref.name}@{ref.revision} -> {ref.path}\n")
    print((ref.path / "README.md").read_text())
    print(f"total {time.perf_counter() - t0:.0f} s")
    print(f"next: dmzoo zoo list | dmzoo eval model={args.name} solver=dpmsolver++2m steps=10 episodes=50 | "
          f"dmzoo sweep model={args.name} solvers=[ddpm,ddim] steps=[1,2,5,10]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
