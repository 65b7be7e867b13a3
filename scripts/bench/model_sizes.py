"""Parameter counts of the denoisers at the paper's configurations, next to the paper's numbers.

Usage: ``python scripts/bench/model_sizes.py [--timing]``. Networks are built on the ``meta``
device (no memory, no initialisation cost), so the 69 M-parameter Chi_UNet1d is counted instantly.
``--timing`` also builds the robomimic lift-ph networks for real and times the network calls of one
action (50 sampling steps; 58 for DiffusionBC with 8 Diffusion-X steps) at batch 1 on this
machine's CPU, printed with the ratio to DiT1d as the paper's table reports GPU seconds.

Sources: the CleanDiffuser paper's appendix (model size / inference time table for robomimic
low-dim lift-ph, and the RL model-size study: Diffuser ~4 M, IDQL ~1.6 M, DD 4 M / 15 M / 60 M,
IDQL 1.6 M / 6 M / 25 M) and the settings its pipelines use (robomimic lift: obs 19, action 10
absolute / 7 delta, 2 observation steps; D4RL walker2d / halfcheetah: obs 17, action 6). The
paper counts the denoiser alone (condition encoders excluded); so does this table.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from dmzoo.nn import build_denoiser  # noqa: E402

TOLERANCE = 0.05


@dataclass(frozen=True)
class Row:
    """One table row: what is built, how, and the paper's size (millions) if it gives one."""

    model: str
    setting: str
    build: Callable[[], torch.nn.Module]
    paper_m: float | None
    note: str = ""
    # Parameters the paper's count includes that dmzoo's network does not have (see ``note``).
    paper_extra: int = 0
    # The paper gives only a rounded nominal size and no config (the scaled RL models): reported,
    # not held to the 5 % tolerance.
    nominal: bool = False
    # Network calls per action for the inference-time column (robomimic lift-ph rows only).
    calls: int = 0
    x_shape: tuple[int, ...] = ()
    cond_shape: tuple[int, ...] = ()


def _chi_transformer_unused_mlp(d_model: int = 256) -> int:
    # The counted implementation defines a d_model -> 4 d_model -> d_model MLP ("cond_encoder")
    # that its forward pass never calls; dmzoo does not build it.
    return d_model * 4 * d_model + 4 * d_model + 4 * d_model * d_model + d_model


def rows() -> list[Row]:
    """The table's rows (build functions are called on the meta device)."""
    return [
        Row("Chi_UNet1d", "DP, lift-ph low-dim: down dims 256-512-1024, kernel 5, obs 2x19",
            lambda: build_denoiser("Chi_UNet1d", x_dim=10, cond_dim=38, model_dim=256, emb_dim=256, dim_mult=(1, 2, 4)), 68.91,
            calls=50, x_shape=(16, 10), cond_shape=(38,)),
        Row("Chi_Transformer", "DP, lift-ph low-dim: d 256, 4 heads, 8 layers, horizon 10, 2 obs tokens",
            lambda: build_denoiser("Chi_Transformer", x_dim=10, max_horizon=10, cond_dim=19, n_cond_tokens=2,
                                   d_model=256, n_heads=4, n_layers=8), 9.50,
            note="paper's count includes an MLP that is defined but never used in the forward pass "
                 f"({_chi_transformer_unused_mlp() / 1e6:.2f} M); with it added the sizes agree",
            paper_extra=_chi_transformer_unused_mlp(), calls=50, x_shape=(10, 10), cond_shape=(2, 19)),
        Row("DiT1d", "DP, lift-ph low-dim: d 384, 12 heads, depth 6, emb 256, horizon 10",
            lambda: build_denoiser("DiT1d", x_dim=10, max_horizon=10, cond_dim=256, emb_dim=256, d_model=384, n_heads=12, depth=6), 16.59,
            calls=50, x_shape=(10, 10), cond_shape=(256,)),
        Row("DiT1d", "DiffusionBC, lift-ph low-dim: same network, delta actions (7)",
            lambda: build_denoiser("DiT1d", x_dim=7, max_horizon=2, cond_dim=256, emb_dim=256, d_model=384, n_heads=12, depth=6), 16.59,
            calls=58, x_shape=(2, 7), cond_shape=(256,)),
        Row("Pearce_MLP", "DiffusionBC, lift-ph low-dim: emb 128, hidden 512, 2 obs steps x 128",
            lambda: build_denoiser("Pearce_MLP", x_dim=7, cond_dim=256, emb_dim=128, hidden_dim=512), 0.83,
            calls=58, x_shape=(7,), cond_shape=(256,)),
        Row("Janner_UNet1d", "Diffuser, walker2d: model dim 32, dim_mult (1, 2, 4, 8), kernel 5",
            lambda: build_denoiser("Janner_UNet1d", x_dim=23, model_dim=32, emb_dim=32, dim_mult=(1, 2, 4, 8)), 4.0,
            note="the paper says 'about 4 M'"),
        Row("Janner_UNet1d", "Diffuser, halfcheetah: model dim 32, dim_mult (1, 4, 8), kernel 5",
            lambda: build_denoiser("Janner_UNet1d", x_dim=23, model_dim=32, emb_dim=32, dim_mult=(1, 4, 8)), None,
            note="the locomotion U-Net with one level fewer"),
        Row("LNResnet", "IDQL: hidden 256, 3 blocks, time emb 64, obs embedding 64",
            lambda: build_denoiser("LNResnet", x_dim=6, cond_dim=64, emb_dim=64, hidden_dim=256, n_blocks=3), 1.6,
            note="the paper says 'approximately 1.6 M'"),
        Row("LNResnet", "IDQL x4: hidden 512",
            lambda: build_denoiser("LNResnet", x_dim=6, cond_dim=64, emb_dim=64, hidden_dim=512, n_blocks=3), 6.0,
            note="the paper names the scaled models by a rounded nominal size (each step x4) and gives no "
                 "config; doubling the width (the natural x4 step) gives 6.4 M against the nominal 6 M", nominal=True),
        Row("LNResnet", "IDQL x16: hidden 1024",
            lambda: build_denoiser("LNResnet", x_dim=6, cond_dim=64, emb_dim=64, hidden_dim=1024, n_blocks=3), 25.0,
            note="scaled config inferred (width x4), nominal size", nominal=True),
        Row("DiT1d", "DD, halfcheetah: d 320, 10 heads, depth 2, emb 128, horizon 32",
            lambda: build_denoiser("DiT1d", x_dim=17, max_horizon=32, cond_dim=128, emb_dim=128, d_model=320, n_heads=10, depth=2), 4.0,
            note="the paper says 4 M"),
        Row("DiT1d", "DD x4: d 320, 10 heads, depth 8",
            lambda: build_denoiser("DiT1d", x_dim=17, max_horizon=32, cond_dim=128, emb_dim=128, d_model=320, n_heads=10, depth=8), 15.0,
            note="scaled config inferred (depth x4), nominal size", nominal=True),
        Row("DiT1d", "DD x16: d 320, 10 heads, depth 32",
            lambda: build_denoiser("DiT1d", x_dim=17, max_horizon=32, cond_dim=128, emb_dim=128, d_model=320, n_heads=10, depth=32), 60.0,
            note="scaled config inferred (depth x16), nominal size", nominal=True),
        Row("SfBC_UNet", "SfBC: hidden 512-256-128, emb 64, obs embedding 64",
            lambda: build_denoiser("SfBC_UNet", x_dim=6, cond_dim=64, emb_dim=64), None),
        Row("DQL_MLP", "DQL: 3 x 256 Mish, time emb 16, obs 17",
            lambda: build_denoiser("DQL_MLP", x_dim=6, cond_dim=17), None),
        Row("Pearce_Transformer", "DiffusionBC: emb 128, tokens 64, 16 heads, 4 layers, 2 obs tokens",
            lambda: build_denoiser("Pearce_Transformer", x_dim=7, cond_dim=128, n_cond_tokens=2), None),
    ]


def count(row: Row) -> int:
    """Parameters of the row's network, built on the meta device."""
    with torch.device("meta"):
        net = row.build()
    return sum(p.numel() for p in net.parameters())


def measure() -> list[dict]:
    """One dict per row: counts, the relative difference to the paper and whether it is within 5 %."""
    results = []
    for row in rows():
        n = count(row)
        entry = {"model": row.model, "setting": row.setting, "ours_m": n / 1e6, "paper_m": row.paper_m, "note": row.note}
        if row.paper_m is not None:
            entry["diff"] = (n + row.paper_extra) / (row.paper_m * 1e6) - 1.0
            entry["raw_diff"] = n / (row.paper_m * 1e6) - 1.0
            entry["ok"] = row.nominal or abs(entry["diff"]) <= TOLERANCE
            entry["nominal"] = row.nominal
        results.append(entry)
    return results


@torch.inference_mode()
def time_row(row: Row, repeats: int = 3) -> float:
    """Best-of-``repeats`` seconds for the network calls of one action at batch 1 (CPU)."""
    torch.manual_seed(0)
    net = row.build().eval()
    x, c = torch.randn(1, *row.x_shape), torch.randn(1, *row.cond_shape)
    t = torch.full((1,), 0.5)
    net(x, t, c)  # warm-up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(row.calls):
            net(x, t, c)
        best = min(best, time.perf_counter() - start)
    return best


def print_timing() -> None:
    """The inference-time column for the robomimic lift-ph rows, with ratios to DiT1d (DP)."""
    timed = [(row, time_row(row)) for row in rows() if row.calls]
    reference = next(sec for row, sec in timed if row.model == "DiT1d")
    print(f"\n{'model':<19} {'calls':>5} {'CPU s':>8} {'/ DiT1d':>8}  setting")
    for row, sec in timed:
        print(f"{row.model:<19} {row.calls:>5} {sec:>8.3f} {sec / reference:>8.2f}  {row.setting}")
    print("paper (GPU s, same rows): 0.405, 0.343, 0.194, 0.217, 0.062 -> ratios 2.09, 1.77, 1.00, 1.12, 0.32")
    print("(batch-1 GPU calls are bound by kernel launches, CPU calls by arithmetic, so the ratios differ:"
          " on a CPU the 69 M-parameter U-Net is the slowest by far)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timing", action="store_true", help="also time the robomimic lift-ph networks on the CPU")
    parser.add_argument("--threads", type=int, default=1,
                        help="intra-op threads for --timing (1 by default: batch-1 calls gain little from more, "
                             "and a shared CPU makes them stall)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = measure()
    print(f"{'model':<19} {'ours (M)':>9} {'paper (M)':>9} {'diff':>7}  setting / note")
    failed = False
    for r in results:
        if r["paper_m"] is None:
            print(f"{r['model']:<19} {r['ours_m']:>9.2f} {'-':>9} {'-':>7}  {r['setting']}")
        else:
            status = "  (nominal)" if r["nominal"] else ("" if r["ok"] else "  ** outside 5 % **")
            failed |= not r["ok"]
            print(f"{r['model']:<19} {r['ours_m']:>9.2f} {r['paper_m']:>9.2f} {100 * r['raw_diff']:>+6.1f}%  {r['setting']}{status}")
        if r["note"]:
            print(f"{'':<19} {'':>9} {'':>9} {'':>7}  note: {r['note']}"
                  + (f" (adjusted diff {100 * r['diff']:+.1f}%)" if r.get("diff") is not None and r["diff"] != r["raw_diff"] else ""))
    if args.timing:
        print_timing()
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
