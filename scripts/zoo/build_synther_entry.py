"""Turn a trained SynthER run into a shipped zoo entry (``zoo_cards/<name>/``).

A synthesizer has no rollout score of its own, so its card carries what
``scripts/train/synther_results.py`` measured: the **downstream score gain** (the offline-RL
algorithm trained on the SynthER-augmented data minus the same algorithm, budget and seeds on the
original data, in D4RL-normalised points, with a 95% interval from the two standard errors) as
the ``model-index`` score, and the fidelity of the default sampling (dynamics error against the
simulator, reward error, terminal agreement) next to it. The entry is staged in a temporary
folder, checked (checksums, it loads, ``synthesize()`` returns finite transitions) and renamed
into place.

    python scripts/zoo/build_synther_entry.py --run runs/synther-study/synther \
        --results runs/synther-study/results.json --name hopper-medium-replay-synther --steps 32 \
        --command "dmzoo train experiment=synther_hopper_medium_replay_cpu"
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np


def pooled(rows: list[dict[str, Any]]) -> tuple[float, float, int]:
    """Mean and standard error of the per-episode scores of ``rows`` pooled together."""
    scores = np.concatenate([np.asarray(r["episode_scores"], dtype=np.float64) for r in rows])
    return float(scores.mean()), float(scores.std(ddof=1) / math.sqrt(scores.size)), int(scores.size)


def synthesizer_evaluation(results: dict[str, Any], solver: str, steps: int) -> tuple[dict[str, Any], list[str]]:
    """The card's ``evaluation`` block and the body's tables from a ``synther_results.py`` results file."""
    rows = results.get("downstream") or []
    if not rows:
        raise ValueError("the results file has no downstream runs; run synther_results.py's downstream stage")
    algos = sorted({r["algo"] for r in rows})
    if len(algos) != 1:
        raise ValueError(f"the results file mixes downstream algorithms {algos}; the card reports one")
    original = [r for r in rows if r["data"] == "original"]
    augmented = [r for r in rows if r["data"] != "original"]
    if not original or not augmented:
        raise ValueError("the results file needs runs on both the original and the augmented data")
    (m0, s0, n0), (m1, s1, n1) = pooled(original), pooled(augmented)
    gain, se = m1 - m0, math.hypot(s0, s1)
    evaluation: dict[str, Any] = {
        "metric": f"downstream score gain of {algos[0]} (augmented - original data, D4RL-normalised points)",
        "score": gain, "score_ci_low": gain - 1.96 * se, "score_ci_high": gain + 1.96 * se,
        "augmented_score": m1, "augmented_score_stderr": s1, "original_score": m0, "original_score_stderr": s0,
        "episodes": min(n0, n1), "downstream_algorithm": algos[0], "augmented_data": augmented[0]["data"],
        "solver": solver, "steps": steps,
    }
    fid = (results.get("fidelity") or {}).get(f"{solver}-{steps}")
    if fid:
        evaluation.update({f"fidelity_{k}": float(v) for k, v in fid.items()})
    lines = ["| data | algorithm | episodes | score (mean +- s.e.) |", "| --- | --- | --- | --- |",
             f"| original | {algos[0]} | {n0} | {m0:.1f} +- {s0:.1f} |",
             f"| {augmented[0]['data']} | {algos[0]} | {n1} | {m1:.1f} +- {s1:.1f} |", ""]
    fidelity = results.get("fidelity") or {}
    if fidelity:
        lines += ["Fidelity (dynamics error against the simulator; `real` = dataset transitions):", "",
                  "| sample | dynamics MSE (std units) | reward MAE | terminal agreement |", "| --- | --- | --- | --- |"]
        lines += [f"| {k} | {v['dynamics_mse_normalized']:.4f} | {v['reward_mae']:.3f} | "
                  f"{v['terminal_agreement']:.3f} |" for k, v in fidelity.items()]
    return evaluation, lines


def main(argv: list[str] | None = None) -> int:
    from dmzoo.algos.export import read_config
    from dmzoo.zoo.api import dataset_card, find_export, load, stage_entry
    from dmzoo.zoo.local import revision_id, shipped_zoo_root, write_shipped_entry

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, help="run folder of `dmzoo train` (or an export folder)")
    p.add_argument("--results", required=True, type=Path, help="results.json of scripts/train/synther_results.py")
    p.add_argument("--name", required=True, help="entry name in zoo_cards/")
    p.add_argument("--solver", default="ddim", help="the card's default solver")
    p.add_argument("--steps", type=int, required=True, help="the card's default steps (those used to upsample)")
    p.add_argument("--command", required=True, help="the training command, recorded in the card")
    p.add_argument("--description", default="")
    p.add_argument("--out", default=str(shipped_zoo_root()))
    args = p.parse_args(argv)

    try:
        export = find_export(args.run)
        config = read_config(export)
        if config.get("algorithm") != "synther":
            raise ValueError(f"{export} holds a {config.get('algorithm')!r} model, not a synthesizer")
        if not args.results.is_file():
            raise FileNotFoundError(f"results file {args.results} does not exist")
        evaluation, lines = synthesizer_evaluation(json.loads(args.results.read_text()), args.solver, args.steps)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    dataset = config.get("dataset")
    body = [args.description.strip(), "", "Measured on this project's machine (shared 2-core CPU):", "", *lines]

    def stage(folder: Path) -> None:
        stage_entry(export, folder, args.name, task=config.get("task"), dataset=dataset, evaluation=evaluation,
                    default_solver=args.solver, default_steps=args.steps, training_command=args.command,
                    data_card=dataset_card(dataset), tags=["synthesizer", "data-augmentation"],
                    description="\n".join(body).strip())

    def samples_finite(folder: Path) -> None:
        sample = load(folder).synthesize(16)  # the staged entry loads and samples with its card's defaults
        if not all(np.all(np.isfinite(v)) for v in sample.values()):
            raise ValueError("the staged synthesizer produced non-finite transitions")

    target = write_shipped_entry(args.out, args.name, stage, check=samples_finite)
    print(f"wrote {target} (revision {revision_id(target)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
