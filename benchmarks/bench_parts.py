"""Side-by-side timings of single optimisations on the real modules (forward + backward).

    python benchmarks/bench_parts.py --preset tiny --batch 16 --length 64 --rounds 3 --threads 1
    python benchmarks/bench_parts.py --methods --compile --preset     # paper-size H (6 slots, 4 layers)

Each part is timed as "reference" and "optimised" once per round (which goes first alternates),
after one warm-up of each; printed per part: seconds of each round, and optimised / reference per round
with median, min and max. Parts:
  decoder_channels_last   ConvDecoder + pixel MSE: channels-last convs vs the plain NCHW path
  backbone_checkpoint     ResNet backbone: activation checkpointing vs stored activations
                          (a cost: it trades time for memory)
  adamw_fused             clip_grad_norm_ + AdamW step over the world model: fused vs for-loop
  separable_leapfrog      one leapfrog step (no graph, as in imagination) of a separable H at
                          B x T states: the full H in every gradient vs K or V alone
  hamiltonian_compiled    (with --compile) dH/dq of H at 1,024 states as in imagination: eager
                          autograd.grad vs torch.compile(torch.func.grad); prints compile seconds
Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from dreamsac.agent import Agent
from dreamsac.config import load_config
from dreamsac.world_model import InputMatrix, InvariantHamiltonian, leapfrog_step
from dreamsac.world_model.integrators import _grads
from dreamsac.world_model.slots import ResNetBackbone


def parts(method: str, presets: list[str], B: int, T: int) -> dict:
    torch.manual_seed(0)
    cfg = load_config(presets, [f"method={method}", f"replay.batch={B}", f"replay.length={T}", "device=cpu"])
    agent = Agent({"image": (64, 64, 3)}, 6, cfg, "cpu")
    dec = agent.wm.decoder
    feat = torch.randn(B, T, agent.wm.dynamics.feat_dim)
    target = torch.rand(B, T, 64, 64, 3)
    image = torch.randint(0, 256, (B, T, 64, 64, 3), dtype=torch.uint8)

    def decoder_step(channels_last: bool):  # either layout on either decoder, whatever it uses
        def run():
            dec.channels_last = channels_last
            ((dec(feat) - target) ** 2).sum((-3, -2, -1)).mean().backward()
        return run

    out = {f"{method}_decoder_channels_last": (decoder_step(False), decoder_step(True))}
    if method == "dreamsac" and cfg.dreamsac.encoder == "savi":
        width = cfg.dreamsac.backbone_width
        plain, ckpt = ResNetBackbone(width), ResNetBackbone(width, checkpoint=True)
        ckpt.load_state_dict(plain.state_dict())
        out["backbone_checkpoint"] = (lambda: plain(image).square().mean().backward(),
                                      lambda: ckpt(image).square().mean().backward())
    params = [p for p in agent.wm.parameters() if p.requires_grad]
    for p in params:
        p.grad = torch.randn_like(p)
    opts = [torch.optim.AdamW(params, 1e-4, fused=f) for f in (False, True)]

    def opt_step(opt):
        def run():
            for _ in range(10):
                torch.nn.utils.clip_grad_norm_(params, 100.0)
                opt.step()
        return run

    out[f"{method}_adamw_fused_x10"] = (opt_step(opts[0]), opt_step(opts[1]))
    if method == "dreamsac":
        out["separable_leapfrog"] = separable_leapfrog(cfg.dreamsac, B * T)
    return out


def separable_leapfrog(d, starts: int):
    H = InvariantHamiltonian(d.slots, d.coord_dim, d.h_layers, d.h_heads, d.h_width, separable=True)
    g = InputMatrix(d.coord_dim, 6, d.g_hidden)
    q, p, a = torch.randn(starts, d.slots, d.coord_dim), torch.randn(starts, d.slots, d.coord_dim), torch.randn(starts, 6)

    def full(q, p):  # hides `separable`: every gradient evaluates K + V
        return H(q, p)

    def run(h):
        def step():
            with torch.no_grad():
                leapfrog_step(h, g, q, p, a, 0.1)
        return step

    return run(full), run(H)


def compiled_hamiltonian(presets: list[str], starts: int) -> tuple[dict, float]:
    """Eager vs compiled dH/dq of the configured H (no graph kept, as in imagination)."""
    d = load_config(presets, []).dreamsac
    torch.manual_seed(0)
    H = InvariantHamiltonian(d.slots, d.coord_dim, d.h_layers, d.h_heads, d.h_width)
    q, p = torch.randn(starts, d.slots, d.coord_dim), torch.randn(starts, d.slots, d.coord_dim)
    grad_q = torch.compile(torch.func.grad(lambda q, p: H(q, p).sum(), argnums=0))
    start = time.perf_counter()
    with torch.no_grad():
        compiled = grad_q(q, p)
    seconds = time.perf_counter() - start
    eager = _grads(H, q, p, (0,), False)[0]
    torch.testing.assert_close(compiled, eager, rtol=1e-4, atol=1e-5)  # the same function

    def run_compiled():
        with torch.no_grad():
            grad_q(q, p)

    return {"hamiltonian_compiled": (lambda: _grads(H, q, p, (0,), False), run_compiled)}, seconds


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--methods", nargs="*", default=["dreamsac", "dreamerv3"],
                   help="methods whose parts to time (none: only --compile)")
    p.add_argument("--preset", nargs="*", default=["tiny"])
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--length", type=int, default=64)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--parts", nargs="*", help="time only the parts whose name contains one of these")
    p.add_argument("--compile", action="store_true",
                   help="also time torch.compile of the H gradient (compiling takes minutes on a CPU)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    report, todo = {}, {}
    for method in args.methods:
        todo.update(parts(method, args.preset, args.batch, args.length))
    if args.compile:
        compiled, seconds = compiled_hamiltonian(args.preset, args.batch * args.length)
        todo.update(compiled)
        report["hamiltonian_compile_seconds"] = seconds
    if args.parts:
        todo = {k: v for k, v in todo.items() if any(w in k for w in args.parts)}
    for name, (ref, opt) in todo.items():
        ref(), opt()  # warm-up
        times = {"reference": [], "optimised": []}
        for r in range(args.rounds):
            pair = (("reference", ref), ("optimised", opt))
            for key, fn in (pair if r % 2 == 0 else pair[::-1]):  # alternate who goes first
                start = time.perf_counter()
                fn()
                times[key].append(time.perf_counter() - start)
        ratio = [o / r for o, r in zip(times["optimised"], times["reference"])]
        report[name] = {**{k: [round(x, 4) for x in v] for k, v in times.items()},
                        "optimised_over_reference": {"median": statistics.median(ratio),
                                                     "min": min(ratio), "max": max(ratio)}}
    print(json.dumps({"benchmark": "parts", "preset": args.preset, "batch": [args.batch, args.length],
                      "threads": args.threads, "torch": torch.__version__, "parts": report}, indent=2))


if __name__ == "__main__":
    main()
