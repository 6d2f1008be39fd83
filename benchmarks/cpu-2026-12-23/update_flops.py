"""XLA's FLOP count of one training update (``compiled.cost_analysis()``), per agent, and a check
of how that count treats a ``lax.scan`` (its body once, whatever the trip count).

    python benchmarks/cpu-2026-12-23/update_flops.py [--exp E] [--agents hip,vanilla,oracle]
        [--seeds 5] [--preset smoke] [key=value overrides]

The update program is ``benchmarks/train_throughput.py``'s (every parameter an output, so that
nothing is removed as dead code), one update of ``--seeds`` vmapped seeds from an empty replay
of the run's shapes; nothing is run, only compiled (RESULTS.md, "The ceiling").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from train_throughput import build_programs  # noqa: E402

import hip_jax  # noqa: E402
from hip_jax import experiments  # noqa: E402
from hip_jax.training.trainer import Trainer  # noqa: E402


def flops(compiled) -> float:
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return float(cost.get("flops", 0.0))


def scan_count_check() -> tuple[float, float, float]:
    """The FLOPs XLA counts for a 10-step scan of one product, rolled and unrolled."""
    w, x = jnp.ones((128, 128)), jnp.ones((64, 128))

    def run(x, unroll):
        return jax.lax.scan(lambda c, _: (jnp.tanh(c @ w), None), x, None, length=10,
                            unroll=unroll)[0]

    counts = [flops(jax.jit(lambda x, u=u: run(x, u)).lower(x).compile()) for u in (1, 10)]
    return counts[0], counts[1], 2.0 * 64 * 128 * 128


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--exp", default="halfcheetah_target_velocity_signed_pair_inter")
    p.add_argument("--agents", default="hip,vanilla,oracle")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--preset", default="smoke")
    p.add_argument("overrides", nargs="*", default=["agent.behavior=dreamerv3_tanh"])
    args = p.parse_args(argv)
    hip_jax.enable_compilation_cache()
    rolled, unrolled, one = scan_count_check()
    print(f"10-step scan of one product ({one / 1e6:.1f} MFLOP): counted {rolled / 1e6:.1f} "
          f"MFLOP rolled, {unrolled / 1e6:.1f} unrolled", flush=True)
    for agent in args.agents.split(","):
        config = experiments.build(args.exp, agent, args.preset, args.overrides)
        progs = build_programs(Trainer(config), args.seeds, 1, 1, ("update",))
        count = flops(progs["lowered"]["update"].compile())
        print(f"{agent}: {count / 1e9:.2f} GFLOP per update of {args.seeds} seeds "
              "(scan bodies counted once)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
