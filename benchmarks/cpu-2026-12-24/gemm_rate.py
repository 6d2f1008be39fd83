"""The measured rate of this machine's float32 matrix products at the shapes of the smoke
update (RESULTS.md, "The ceiling"), to stand beside the update's own FLOP rate in place of the
theoretical peak.

    python benchmarks/cpu-2026-12-24/gemm_rate.py [--repeats 5] [--iters 200] [--seeds 5]

Seeds are vmapped in a study, so every weight is per seed and every product of the update is a
batched one, ``seeds`` products of ``M x K`` by ``K x N``. The shapes below are the smoke
preset's (batch 16 x 32, imagination from all 512 posterior states of a seed, 10 steps; MLPs
128 wide, features 80 + 8 of the task, GRU 64 with 3 gates): the RSSM's and imagination's
per-step products (M = 16 or 512), the world model's per-batch products (M = 512), and the
weight gradients of the backward pass (K = 512, the batch contracted). Each product runs
``--iters`` times inside one ``lax.fori_loop`` (its input scaled each iteration by a scalar
from the previous result, so that XLA cannot hoist it), ``--repeats`` times; the median gives
GFLOP/s at ``2 * seeds * M * K * N`` per product. Prints one JSON line per shape and a table.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

# (name, M, K, N) per seed
SHAPES = (
    ("rssm step: GRU gates (16 x 64+64 -> 3 x 64)", 16, 128, 192),
    ("rssm step: prior / posterior MLP (16 x 64 -> 64)", 16, 64, 64),
    ("imagination step: GRU gates (512 x 128 -> 192)", 512, 128, 192),
    ("imagination step: actor MLP in (512 x 80+8 -> 128)", 512, 88, 128),
    ("imagination step: actor MLP hidden (512 x 128 -> 128)", 512, 128, 128),
    ("batch heads: decoder / reward in (512 x 88 -> 128)", 512, 88, 128),
    ("imagined heads: critic in (5120 x 88 -> 128)", 5120, 88, 128),
    ("imagined heads: critic hidden (5120 x 128 -> 128)", 5120, 128, 128),
    ("weight gradient over the batch (128 x 512 -> 128)", 128, 512, 128),
    ("weight gradient over imagination (88 x 5120 -> 128)", 88, 5120, 128),
)


def rate(seeds: int, m: int, k: int, n: int, iters: int, repeats: int) -> tuple[float, float]:
    kx, kw = jax.random.split(jax.random.PRNGKey(0))
    x = jax.random.normal(kx, (seeds, m, k), jnp.float32)
    w = jax.random.normal(kw, (seeds, k, n), jnp.float32) / jnp.sqrt(k)

    @jax.jit
    def loop(x, w):
        def body(_, carry):
            s, acc = carry
            y = jnp.einsum("bmk,bkn->bmn", x * (1.0 + 1e-12 * s), w)
            return jnp.mean(y), acc + y[:, 0, 0]
        return jax.lax.fori_loop(0, iters, body, (jnp.float32(0.0), jnp.zeros((seeds,))))

    jax.block_until_ready(loop(x, w))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(loop(x, w))
        times.append(time.perf_counter() - t0)
    t = sorted(times)[len(times) // 2] / iters
    return t, 2.0 * seeds * m * k * n / t / 1e9


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--iters", type=int, default=200)
    p.add_argument("--seeds", type=int, default=5)
    args = p.parse_args()
    rows = []
    for name, m, k, n in SHAPES:
        t, gflops = rate(args.seeds, m, k, n, args.iters, args.repeats)
        rows.append((name, t, gflops))
        print(json.dumps({"shape": name, "seeds": args.seeds, "m": m, "k": k, "n": n,
                          "us_per_product": round(t * 1e6, 2), "gflops": round(gflops, 2),
                          "jax": jax.__version__, "devices": str(jax.devices())}), flush=True)
    print(f"\n| product ({args.seeds} seeds batched) | us per product | GFLOP/s |\n|---|---:|---:|")
    for name, t, gflops in rows:
        print(f"| {name} | {t * 1e6:.1f} | {gflops:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
