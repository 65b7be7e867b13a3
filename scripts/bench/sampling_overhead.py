"""How much the samplers cost beyond the network: sampling time / (network calls x bare forward time).

For each setup (an MLP denoiser for obs 17 / act 6 with 3 x 256 hidden layers at batch 1 and 256,
5 and 50 steps; a 1-D conv UNet at horizon 16, batch 1) it times the bare ``denoiser(x, t, cond)``
call and every solver of every family in the same run, and prints the ratio per solver. A ratio of
1.00 means the sampler adds nothing; the last line is ``overhead: <worst ratio>``.

Forward and sampling blocks alternate, and each number is the minimum over ``--repeats`` blocks.
Times are this thread's CPU time (torch runs on one thread), so other processes on a shared
machine do not inflate one block more than another; the ratio is what the sampler costs.

    python scripts/bench/sampling_overhead.py [--repeats 5] [--block-ms 40] [--quick]
"""

from __future__ import annotations

import argparse
import time

import torch

from dmzoo.diffusion import VP_SOLVERS, ConsistencyModel, EDMDiffusion, RectifiedFlow, VPDiffusion
from dmzoo.nn import ChiUNet1d, DQLMlp, IdentityCondition


def paired_times(forward, sample, forward_calls: int, sample_calls: int, repeats: int) -> tuple[float, float]:
    """Seconds per call of ``forward`` and of ``sample``, timed in alternating blocks so both see the
    same machine load; each is the fastest of ``repeats`` blocks."""
    forward(), sample()  # warm-up
    best_f = best_s = float("inf")
    for _ in range(repeats):
        for fn, calls, is_forward in ((forward, forward_calls, True), (sample, sample_calls, False)):
            start = time.thread_time()
            for _ in range(calls):
                fn()
            per_call = (time.thread_time() - start) / calls
            if is_forward:
                best_f = min(best_f, per_call)
            else:
                best_s = min(best_s, per_call)
    return best_f, best_s


def setups(quick: bool):
    """(name, denoiser, sample shape, condition dim, steps list)."""
    mlp = DQLMlp(x_dim=6, cond_dim=17, hidden_dim=256, n_layers=3).eval()
    unet = ChiUNet1d(x_dim=6, cond_dim=17, model_dim=64, emb_dim=64, dim_mult=(1, 2, 4)).eval()
    out = [("mlp b=1", mlp, (1, 6), [5, 50]), ("mlp b=256", mlp, (256, 6), [5, 50]),
           ("unet1d h=16 b=1", unet, (1, 16, 6), [5, 50])]
    return [(n, m, s, st[:1] if quick else st) for n, m, s, st in out]


def families(denoiser, cond_dim: int):
    enc = IdentityCondition(cond_dim)
    rows = [("vp", VPDiffusion(denoiser, enc, discrete_steps=None), s) for s in VP_SOLVERS]
    rows += [("edm", EDMDiffusion(denoiser, enc), s) for s in EDMDiffusion.solvers]
    rows += [("flow", RectifiedFlow(denoiser, enc), "euler"), ("consistency", ConsistencyModel(denoiser, enc), "consistency")]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--block-ms", type=float, default=40.0, help="length of one timed block")
    parser.add_argument("--quick", action="store_true", help="first step count of each setup only")
    args = parser.parse_args()
    torch.set_num_threads(1)
    # An untrained network drives VP samples to extreme values whose activations underflow to
    # denormal floats, which x86 CPUs process far more slowly; that cost belongs to the input, not to
    # the sampler, so flush denormals to zero as a trained model's well-scaled inputs would.
    torch.set_flush_denormal(True)
    torch.manual_seed(0)
    worst = 0.0
    print(f"{'setup':18s} {'steps':>5s} {'family':12s} {'solver':18s} {'nfe':>4s} {'sample ms':>10s} "
          f"{'forward ms':>10s} {'ratio':>6s}")
    for name, denoiser, shape, step_list in setups(args.quick):
        x = torch.randn(shape)
        cond = torch.randn(shape[0], 17)
        t = torch.full((shape[0],), 0.5)
        with torch.no_grad():
            forward_estimate, _ = paired_times(lambda: denoiser(x, t, cond), lambda: None, 10, 1, 2)
            for steps in step_list:
                for family, model, solver in families(denoiser, 17):
                    prior = torch.zeros(shape)
                    nfe = model.sample(prior, solver, steps, condition=cond).nfe
                    # blocks of about --block-ms for the bare forward and for sampling
                    sample_calls = max(1, min(50, round(args.block_ms * 1e-3 / (nfe * forward_estimate))))
                    forward, sample = paired_times(lambda: denoiser(x, t, cond),
                                                   lambda: model.sample(prior, solver, steps, condition=cond),
                                                   sample_calls * nfe, sample_calls, args.repeats)
                    ratio = sample / (nfe * forward)
                    worst = max(worst, ratio)
                    print(f"{name:18s} {steps:5d} {family:12s} {solver:18s} {nfe:4d} {1e3 * sample:10.3f} "
                          f"{1e3 * forward:10.4f} {ratio:6.3f}", flush=True)
    print(f"overhead: {worst:.3f}")


if __name__ == "__main__":
    main()
