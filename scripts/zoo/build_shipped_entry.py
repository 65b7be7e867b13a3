"""Turn a trained run into an entry of the project's shipped zoo (``zoo_cards/<name>/``).

Evaluates the run's exported (EMA) model on its task with every requested solver, from the same
evaluation seeds, writes the model card (score of the default solver in ``model-index``, the full
solver table in the card body, the training command and the dataset's data card) and places the
entry in ``zoo_cards/<name>/`` through a temporary folder and a rename.

    python scripts/zoo/build_shipped_entry.py --run RUN_DIR --name pusht-diffusion-policy \
        --solvers ddim,ddpm --steps 5 --episodes 50 --command "dmzoo train experiment=dp_pusht_cpu ..."
"""

from __future__ import annotations

import argparse
import sys

from dmzoo.algos.export import load_export, read_config
from dmzoo.envs.agent import resolve_agent
from dmzoo.envs.evaluate import evaluate
from dmzoo.zoo.api import dataset_card, find_export, stage_entry
from dmzoo.zoo.local import revision_id, shipped_zoo_root, write_shipped_entry


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, help="run folder of `dmzoo train` (or an export folder)")
    p.add_argument("--name", required=True, help="entry name in zoo_cards/")
    p.add_argument("--solvers", default="ddim,ddpm", help="comma-separated; the first is the card's default")
    p.add_argument("--steps", type=int, required=True, help="sampling steps of the evaluation (the card's default)")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--num-envs", type=int, default=10)
    p.add_argument("--seed", type=int, default=100000)
    p.add_argument("--command", required=True, help="the training command, recorded in the card")
    p.add_argument("--description", default="")
    p.add_argument("--task", help="evaluation task (default: the one the export records)")
    p.add_argument("--dataset", help="training dataset (default: the one the export records)")
    p.add_argument("--out", default=str(shipped_zoo_root()))
    args = p.parse_args(argv)

    export = find_export(args.run)
    config = read_config(export)
    module = load_export(export)
    task = args.task or config.get("task") or (config.get("eval") or {}).get("task")
    dataset = args.dataset or config.get("dataset")
    if not task:
        raise SystemExit(f"error: {export}/config.yaml records no task")
    solvers = [s for s in args.solvers.split(",") if s]
    table = []
    for solver in solvers:
        agent = resolve_agent(module, {"solver": solver, "steps": args.steps})
        result = evaluate(agent, task, episodes=args.episodes, num_envs=args.num_envs, seed=args.seed, progress=False)
        s = result.summary
        table.append({"solver": solver, "steps": args.steps, **{k: float(s[k]) for k in
                      ("score", "score_ci_low", "score_ci_high", "success_rate", "latency_ms")}})
        print(f"{solver} x {args.steps}: score {s['score']:.3f} [{s['score_ci_low']:.3f}, {s['score_ci_high']:.3f}] "
              f"success {s['success_rate']:.2f}", flush=True)
    best = table[0]
    evaluation = {"score": best["score"], "score_ci_low": best["score_ci_low"], "score_ci_high": best["score_ci_high"],
                  "success_rate": best["success_rate"], "episodes": args.episodes, "solver": best["solver"],
                  "steps": args.steps, "eval_seed": args.seed}
    lines = [args.description.strip(), "",
             "Measured on this project's machine (CPU), same evaluation seeds per row:", "",
             "| solver | steps | score | 95% CI | success |", "| --- | --- | --- | --- | --- |"]
    lines += [f"| {r['solver']} | {r['steps']} | {r['score']:.3f} | "
              f"[{r['score_ci_low']:.3f}, {r['score_ci_high']:.3f}] "
              f"| {r['success_rate']:.2f} |" for r in table]
    target = write_shipped_entry(args.out, args.name, lambda folder: stage_entry(
        export, folder, args.name, task=task, dataset=dataset, evaluation=evaluation,
        default_solver=best["solver"], default_steps=args.steps, training_command=args.command,
        data_card=dataset_card(dataset), description="\n".join(lines).strip()))
    print(f"wrote {target} (revision {revision_id(target)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
