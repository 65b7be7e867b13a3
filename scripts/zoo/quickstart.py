"""The zoo quickstart: shipped PushT policy -> two solvers -> a short training run -> published -> its card.

1. load the Diffusion Policy shipped in ``zoo_cards/`` (offline, verified by sha256),
2. evaluate it on PushT with two solvers at the card's step count,
3. train a short Diffusion Policy run on the generated PushT data (skipped, with a message, when
   the dataset has not been generated: ``dmzoo data make pusht_state --out DIR``),
4. publish that run to the local zoo (``$DMZOO_HOME``) and print its model card.

    python scripts/zoo/quickstart.py [--episodes 10] [--train-steps 200] [--run-dir runs/quickstart]
"""

from __future__ import annotations

import argparse
import sys
import time

SHIPPED_POLICY = "pusht-diffusion-policy"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--num-envs", type=int, default=5)
    p.add_argument("--train-steps", type=int, default=200)
    p.add_argument("--run-dir", default="runs/quickstart")
    p.add_argument("--name", default="quickstart-dp-pusht")
    args = p.parse_args(argv)

    import dmzoo.zoo as zoo
    from dmzoo.envs.agent import resolve_agent
    from dmzoo.envs.evaluate import evaluate

    print(f"== 1. load {SHIPPED_POLICY} from the zoo")
    model = zoo.load(SHIPPED_POLICY)
    entry = model.zoo_entry
    print(f"   {entry['algorithm']} on {entry['task']}, revision {entry['revision']} ({entry['source']}), "
          f"card score {entry['score']:.3f} with {entry['default_solver']} x {entry['default_steps']}")

    print("== 2. evaluate it with two solvers (same seeds)")
    for solver in ("ddim", "dpmsolver++2m"):
        start = time.perf_counter()
        agent = resolve_agent(model, {"solver": solver, "steps": int(entry["default_steps"])})
        s = evaluate(agent, entry["task"], episodes=args.episodes, num_envs=args.num_envs, seed=100000,
                     progress=False).summary
        print(f"   {solver:>12} x {entry['default_steps']}: score {s['score']:.3f} "
              f"[{s['score_ci_low']:.3f}, {s['score_ci_high']:.3f}] over {args.episodes} episodes "
              f"({time.perf_counter() - start:.0f} s)")

    print(f"== 3. train a short run ({args.train_steps} steps)")
    try:
        from dmzoo.train import compose_config, train

        cfg = compose_config(["experiment=dp_pusht_cpu", f"trainer.max_steps={args.train_steps}",
                              "callbacks.rollout.episodes=2", "callbacks.rollout.num_envs=2",
                              f"run_dir={args.run_dir}"])
        result = train(cfg, run_dir=args.run_dir)
    except FileNotFoundError as err:
        print(f"   skipped: {err}")
        return 0
    print(f"   trained {result.metrics.get('global_step')} steps in {result.train_time_s:.0f} s -> {result.export_dir}")

    print(f"== 4. publish it to the local zoo as {args.name}")
    ref = zoo.publish(result.run_dir, args.name, training_command=f"python scripts/zoo/quickstart.py "
                      f"--train-steps {args.train_steps}")
    print(f"   {ref.name}@{ref.revision} -> {ref.path}")
    print((ref.path / "README.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
