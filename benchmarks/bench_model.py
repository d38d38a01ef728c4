"""World-model throughput on CPU: frozen-encoder inference and autoencoder training.

    python benchmarks/bench_model.py [--seconds 2.5]

Inference goes through `FrozenEncoder.encode` on uint8 (B, 64, 64, 3) maps, as the policy
will call it (conversion to float included), at batch 1 (one env.state() per call) and 64.
Training is the step of `wm_encoder.training` (uint8 → float, forward, the default BCE
objective, backward, Adam, with the loop's CPU settings: denormals flushed) at batch 64, with
and without skip connections. Each figure is measured with torch's default thread count and
with 1 thread, after a warm-up, for about `--seconds` each. The maps are 64 real global maps
of 32-robot scenes; the weights are fresh (sparse maps make many activations tiny, and
denormal floats are slow on CPUs, so real maps matter for the figure). A second table
compares float32 and bfloat16 inference (`FrozenEncoder.with_precision`) at batch 1–64.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import torch

import mapf_env
from wm_encoder.config import ModelConfig, TrainConfig
from wm_encoder.export import FrozenEncoder, native_bfloat16
from wm_encoder.model import (
    MapAutoencoder,
    MapEncoder,
    count_parameters,
    denormals_flushed,
    maps_to_tensor,
)
from wm_encoder.training import reconstruction_loss, training_numerics


def rate(work: Callable[[], None], items: int, seconds: float) -> float:
    """Items per second of `work` (each call handles `items`), after a short warm-up."""
    for _ in range(3):
        work()
    calls, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds or calls < 3:
        work()
        calls += 1
    return calls * items / elapsed


def env_maps(count: int, n_agents: int = 32) -> np.ndarray:
    """`count` real global maps: random-action scenes of the environment."""
    env = mapf_env.parallel_env(n_agents=n_agents)
    rng = np.random.default_rng(0)
    maps = []
    for episode in range(count):
        env.reset(seed=episode)
        for _ in range(5):
            env.step(dict(zip(env.agents, rng.uniform(-1, 1, (n_agents, 2)), strict=True)))
        maps.append(env.state())
    return np.stack(maps)


def inference_rate(maps: np.ndarray, batch: int, seconds: float,
                   precision: str = "float32", packed: bool = True) -> float:
    """Maps/s through FrozenEncoder.encode at `batch` maps a call, in `precision`.

    With bfloat16 it runs the prepacked program, or with `packed` False the eager bfloat16 module.
    """
    encoder = FrozenEncoder(MapEncoder(ModelConfig())).with_precision(precision, packed)
    return rate(lambda: encoder.encode(maps[:batch]), batch, seconds)


def print_precision_table(maps: np.ndarray, seconds: float) -> None:
    """Print float32 vs bfloat16 encode rates, and the h differences.

    The rates are at the batch sizes training uses (one map per scene), denormals flushed as
    `sb3_ext.map_to_latent.MapToLatent` runs it. bfloat16 is measured as the eager module copy and
    as the prepacked oneDNN program (`wm_encoder.packed`, what ``encode`` runs where it is
    available).
    """
    encoder = FrozenEncoder(MapEncoder(ModelConfig()))
    exact = encoder.encode(maps)
    packed = encoder.with_precision("bfloat16")
    eager = encoder.with_precision("bfloat16", packed=False)
    print(f"\nbfloat16 natively supported: {native_bfloat16()}; prepacked program in use: "
          f"{packed._packed(8) is not None}")
    for name, variant in (("eager", eager), ("packed", packed)):
        error = float(np.abs(variant.encode(maps) - exact).max() / np.abs(exact).max())
        print(f"max |h_bf16 - h_fp32| / max |h_fp32|, {name}: {error:.4f}")
    print("\n| batch | float32 maps/s | bfloat16 eager maps/s | bfloat16 packed maps/s | "
          "packed vs float32 | packed vs eager |")
    print("|---|---|---|---|---|---|")
    with denormals_flushed():
        for batch in (1, 4, 8, 16, 64):
            fp32 = inference_rate(maps, batch, seconds)
            bf16 = inference_rate(maps, batch, seconds, "bfloat16", packed=False)
            fast = inference_rate(maps, batch, seconds, "bfloat16")
            print(f"| {batch} | {fp32:,.0f} | {bf16:,.0f} | {fast:,.0f} | {fast / fp32:.2f}× | "
                  f"{fast / bf16:.2f}× |", flush=True)


def training_rate(maps: np.ndarray, skips: bool, seconds: float) -> float:
    """Training images/s of the autoencoder, one step = the training loop's (BCE, Adam)."""
    model = MapAutoencoder(ModelConfig(skip_connections=skips))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    loss_name = TrainConfig().loss

    def step() -> None:
        loss = reconstruction_loss(model, maps_to_tensor(maps), loss_name)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        loss.item()

    with training_numerics(torch.device("cpu")):
        return rate(step, len(maps), seconds)


def main() -> None:
    """Print encoder inference and autoencoder training rates per thread count, then precisions."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.5,
                        help="measuring time per figure (default 2.5)")
    args = parser.parse_args()
    default_threads = torch.get_num_threads()
    maps = env_maps(64)
    for skips in (True, False):
        model = MapAutoencoder(ModelConfig(skip_connections=skips))
        print(f"autoencoder, skips {skips}: {count_parameters(model):,} parameters "
              f"(encoder {count_parameters(model.encoder):,})")
    print(f"torch {torch.__version__}, default threads {default_threads}\n")
    print("| threads | encode maps/s, batch 1 | encode maps/s, batch 64 | "
          "train images/s, skips | train images/s, no skips |")
    print("|---|---|---|---|---|")
    for threads in dict.fromkeys((default_threads, 1)):
        torch.set_num_threads(threads)
        figures = (inference_rate(maps, 1, args.seconds), inference_rate(maps, 64, args.seconds),
                   training_rate(maps, True, args.seconds),
                   training_rate(maps, False, args.seconds))
        print(f"| {threads} | " + " | ".join(f"{f:,.0f}" for f in figures) + " |")
    torch.set_num_threads(default_threads)
    print_precision_table(maps, args.seconds)


if __name__ == "__main__":
    main()
