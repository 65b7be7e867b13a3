"""``dmzoo`` command line: dispatches sub-commands to the packages that own them.

Every sub-command takes ``key=value`` arguments: ``train`` passes them to Hydra as overrides,
``eval`` reads them itself, and the argparse-based commands (``data``, ``tasks``) receive them as
``--key value`` (``key=true`` becomes a bare ``--key`` flag), so ``dmzoo tasks tag=pusht`` and
``dmzoo tasks --tag pusht`` are the same. ``COMMANDS`` is the dispatch table: adding a command is
one entry.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import yaml

EVAL_USAGE = ("usage: dmzoo eval model=NAME|hf://ORG/NAME|RUN_OR_EXPORT_DIR [task=NAME] [solver=ddim] [steps=10] "
              "[episodes=50] "
              "[num_envs=10] [seed=0] [temperature=1.0] [diffusion_x_steps=N] [w_cfg=W] [output=FILE.json] "
              "[video_dir=DIR] [progress=true] [torch_threads=1] [ANY_SAMPLING_OPTION=VALUE, e.g. candidates=16]")
# the evaluation's own options; every other key is a sampling option of the model's make_agent()
# (solver, steps, temperature, candidates, w_cg, warm_start, ...), which rejects the ones it lacks
_EVAL_KEYS = {"model", "task", "episodes", "num_envs", "seed", "output", "video_dir", "progress", "vectorization",
              "max_episode_steps", "torch_threads"}


def parse_overrides(args: list[str], allowed: set[str] | None = None) -> dict[str, Any]:
    """``["a=1", "b=x"]`` -> ``{"a": 1, "b": "x"}`` (values read as YAML scalars); a bad argument is a ValueError."""
    out: dict[str, Any] = {}
    for arg in args:
        key, sep, value = arg.partition("=")
        if not sep or not key:
            raise ValueError(f"argument {arg!r} is not key=value")
        if allowed is not None and key not in allowed:
            raise ValueError(f"unknown option {key!r}; expected one of {sorted(allowed)}")
        out[key] = yaml.safe_load(value) if value else None
    return out


def as_flags(args: list[str]) -> list[str]:
    """Turn ``key=value`` arguments into argparse flags (``--key value``); other arguments pass through."""
    out: list[str] = []
    for i, arg in enumerate(args):
        key, sep, value = arg.partition("=")
        follows_flag = i > 0 and args[i - 1].startswith("--") and "=" not in args[i - 1]  # e.g. --rename a=b
        if (not sep or follows_flag or arg.startswith("-") or "/" in key
                or not key.replace("_", "").replace("-", "").isalnum()):
            out.append(arg)
        elif value.lower() == "true":
            out.append(f"--{key.replace('_', '-')}")
        elif value.lower() != "false":
            out += [f"--{key.replace('_', '-')}", value]
    return out


def eval_command(args: list[str]) -> int:
    """``dmzoo eval model=... solver=... steps=...``: re-evaluate a trained model with any sampling options."""
    if not args or args[0] in ("-h", "--help"):
        print(EVAL_USAGE)
        return 0 if args else 2
    try:
        opts = parse_overrides(args)
        if "model" not in opts:
            raise ValueError("model=RUN_OR_EXPORT_DIR is required")
        if opts.get("torch_threads"):
            import torch

            torch.set_num_threads(int(opts["torch_threads"]))  # small networks on a shared CPU: fewer is faster
        from dmzoo.zoo import load_model  # zoo names, hf://org/name, entry, run and export folders
        from dmzoo.envs import evaluate, get_task
        from dmzoo.envs.cli import summary_table, write_json

        module, config = load_model(str(opts["model"]))
        task_name = opts.get("task") or config.get("task")
        if not task_name:
            raise ValueError(f"the model in {opts['model']} does not record its task; pass task=NAME")
        task = get_task(task_name)
        sampling = {k: v for k, v in opts.items() if k not in _EVAL_KEYS and v is not None}
        agent = module.make_agent(seed=int(opts.get("seed", 0)), **sampling)
        result = evaluate(agent, task, episodes=int(opts.get("episodes", 50)), num_envs=int(opts.get("num_envs", 10)),
                          seed=int(opts.get("seed", 0)), vectorization=str(opts.get("vectorization", "sync")),
                          max_episode_steps=opts.get("max_episode_steps"), video_dir=opts.get("video_dir"),
                          progress=bool(opts.get("progress", True)))
    except (ValueError, FileNotFoundError, ModuleNotFoundError) as err:
        print(f"error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    print(f"model {opts['model']}  sampling {agent.sampling}")
    print(summary_table(result))
    if opts.get("output"):
        import dataclasses

        write_json(opts["output"], {"model": str(opts["model"]), "task": result.task, "sampling": agent.sampling,
                                    "summary": result.summary, "records": [dataclasses.asdict(r) for r in result.records]})
    return 0


def _data(args: list[str]) -> int:
    from dmzoo.data.cli import main as data_main

    return data_main(as_flags(args))


def _tasks(args: list[str]) -> int:
    from dmzoo.envs.cli import tasks_main

    return tasks_main(as_flags(args))


def _zoo(args: list[str]) -> int:
    from dmzoo.zoo.cli import zoo_main

    return zoo_main(args)


def _sweep(args: list[str]) -> int:
    from dmzoo.zoo.cli import sweep_main

    return sweep_main(args)


def _train(args: list[str]) -> int:
    from dmzoo.train import main as train_main

    return train_main(args)


def _synthesize(args: list[str]) -> int:
    from dmzoo.algos.synthesize import main as synthesize_main

    return synthesize_main(args)


def _pretrain(args: list[str]) -> int:
    from dmzoo.algos.pretrained import main as pretrained_main

    return pretrained_main(args)


def _adapt(args: list[str]) -> int:
    from dmzoo.algos.adapt_rounds import main as rounds_main

    return rounds_main(args)


COMMANDS: dict[str, tuple[Callable[[list[str]], int], str]] = {
    "train": (_train, "train an algorithm (Hydra overrides: algo=dp task=pusht trainer.max_steps=...)"),
    "eval": (eval_command, "evaluate a trained model by rollouts with any solver / step count"),
    "tasks": (_tasks, "list the registered evaluation tasks"),
    "data": (_data, "import, inspect and generate datasets"),
    "zoo": (_zoo, "model zoo: list | pull NAME | push run=DIR name=NAME | card NAME"),
    "sweep": (_sweep, "score vs sampling steps per solver (model=NAME solvers=[..] steps=[..])"),
    "synthesize": (_synthesize, "upsample a dataset with a trained synthesizer (model=NAME dataset=D size=N out=P)"),
    "pretrain": (_pretrain, "train a shared pretrained piece (iql_critic | inverse_dynamics dataset=D out=P)"),
    "adapt": (_adapt, "AdaptDiffuser self-evolution rounds (CONFIG.yaml [key=value ...])"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = [f"  {name.ljust(width)}  {help_}" for name, (_, help_) in COMMANDS.items()]
    return "usage: dmzoo COMMAND [key=value ...]\n" + "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dmzoo`` script; returns the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(usage())
        return 0 if args else 2
    command = COMMANDS.get(args[0])
    if command is None:
        print(f"error: unknown command {args[0]!r}; expected one of: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    return command[0](args[1:])


if __name__ == "__main__":
    sys.exit(main())
