"""World-model throughput on CPU: frozen-encoder inference and autoencoder training.

    python benchmarks/bench_model.py [--seconds 2.5]

Inference goes through `FrozenEncoder.encode` on uint8 (B, 64, 64, 3) maps, as the policy
will call it (conversion to float included), at batch 1 (one env.state() per call) and 64.
Training is the step of `wm_encoder.train` (uint8 → float, forward, MSE, backward, Adam) at
batch 64, with and without skip connections. Each figure is measured with torch's default
thread count and with 1 thread, after a warm-up, for about `--seconds` each. The weights are
random (speed does not depend on them); the maps are random uint8.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from wm_encoder.config import ModelConfig
from wm_encoder.export import FrozenEncoder
from wm_encoder.model import MapAutoencoder, MapEncoder, count_parameters, maps_to_tensor


def rate(work: Callable[[], None], items: int, seconds: float) -> float:
    """Items per second of `work` (each call handles `items`), after a short warm-up."""
    for _ in range(3):
        work()
    calls, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds or calls < 3:
        work()
        calls += 1
    return calls * items / elapsed


def inference_rate(batch: int, seconds: float) -> float:
    """Maps/s through FrozenEncoder.encode at `batch` maps a call."""
    encoder = FrozenEncoder(MapEncoder(ModelConfig()))
    maps = np.random.default_rng(0).integers(0, 256, (batch, 64, 64, 3), dtype=np.uint8)
    return rate(lambda: encoder.encode(maps), batch, seconds)


def training_rate(skips: bool, seconds: float, batch: int = 64) -> float:
    """Training images/s of the autoencoder at `batch` maps a step."""
    model = MapAutoencoder(ModelConfig(skip_connections=skips))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    maps = np.random.default_rng(0).integers(0, 256, (batch, 64, 64, 3), dtype=np.uint8)

    def step() -> None:
        x = maps_to_tensor(maps)
        loss = F.mse_loss(model(x), x)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        loss.item()

    return rate(step, batch, seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.5,
                        help="measuring time per figure (default 2.5)")
    args = parser.parse_args()
    default_threads = torch.get_num_threads()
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
        figures = (inference_rate(1, args.seconds), inference_rate(64, args.seconds),
                   training_rate(True, args.seconds), training_rate(False, args.seconds))
        print(f"| {threads} | " + " | ".join(f"{f:,.0f}" for f in figures) + " |")
    torch.set_num_threads(default_threads)


if __name__ == "__main__":
    main()
