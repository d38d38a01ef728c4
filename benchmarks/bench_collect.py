"""Map collection throughput and disk use, extrapolated to the thesis preset.

    python benchmarks/bench_collect.py [--agents 2 12 22 32 42 52 64] [--episodes 64]

Runs `wm_encoder.collect.collect` (one process, so one core; torch is not imported) for a few
values of N with the thesis preset's steps per episode and shard size, times it per N, and
measures the bytes written. Cost and size per frame grow with N (more robots to simulate and
to draw, less compressible maps), so each is fitted by least squares as ``a + b N`` over the
measured N and summed over the thesis preset's plan (N = 2..64, 128 episodes of 128 steps):
the thesis figures are extrapolated, not measured. A second part rewrites the collected
shards at other zlib levels to show what the level costs in writing time, size and
decompression time (the latter paid by training).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from wm_encoder.collect import collect
from wm_encoder.config import COLLECT_PRESETS
from wm_encoder.shards import COMPRESS_LEVEL, read_manifest, read_shard, write_shard


def _fit(ns: np.ndarray, values: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Least-squares line through (ns, values), evaluated at targets."""
    design = np.stack([np.ones_like(ns), ns], axis=1)
    (a, b), *_ = np.linalg.lstsq(design, values, rcond=None)
    return a + b * targets


def main() -> None:
    """Collect at each N; print throughput, disk use, the thesis extrapolation and zlib levels."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[2, 12, 22, 32, 42, 52, 64])
    parser.add_argument("--episodes", type=int, default=64, help="episodes per N")
    parser.add_argument("--levels", type=int, nargs="*", default=[1, 3, 6],
                        help="zlib levels to compare on the collected shards")
    args = parser.parse_args()
    thesis = COLLECT_PRESETS["thesis"]
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for n in args.agents:
            config = dataclasses.replace(thesis, agent_counts=(n,),
                                         episodes_per_count=args.episodes)
            root = Path(scratch) / f"n{n}"
            start = time.perf_counter()
            manifest = collect(config, root, progress=False)
            seconds = time.perf_counter() - start
            frames = sum(s["n_frames"] for s in manifest["shards"])
            size = sum(s["bytes"] for s in manifest["shards"])
            rows.append((n, frames, seconds, size, root))
        print(f"## Collection (zlib level {COMPRESS_LEVEL}, {thesis.steps_per_episode} steps per "
              f"episode, {thesis.episodes_per_shard} episodes per shard, one process)\n")
        print("| N | frames | frames/s | us/frame | bytes/frame | MB/1000 frames |")
        print("|---|---|---|---|---|---|")
        for n, frames, seconds, size, _ in rows:
            print(f"| {n} | {frames} | {frames / seconds:,.0f} | {seconds / frames * 1e6:.0f} | "
                  f"{size / frames:.0f} | {size / frames / 1e3:.3f} |")
        total_frames = sum(r[1] for r in rows)
        total_seconds = sum(r[2] for r in rows)
        total_bytes = sum(r[3] for r in rows)
        print(f"| all | {total_frames} | {total_frames / total_seconds:,.0f} | "
              f"{total_seconds / total_frames * 1e6:.0f} | {total_bytes / total_frames:.0f} | "
              f"{total_bytes / total_frames / 1e3:.3f} |\n")

        ns = np.array([r[0] for r in rows], float)
        targets = np.array(thesis.agent_counts, float)
        per_n = thesis.episodes_per_count * thesis.steps_per_episode
        seconds = per_n * _fit(ns, np.array([r[2] / r[1] for r in rows]), targets).sum()
        size = per_n * _fit(ns, np.array([r[3] / r[1] for r in rows]), targets).sum()
        print(f"Thesis preset ({thesis.n_frames:,} frames, N = {thesis.agent_counts[0]}.."
              f"{thesis.agent_counts[-1]}), EXTRAPOLATED from a partial run of "
              f"{total_frames:,} frames at N = {', '.join(map(str, args.agents))} "
              f"(per-frame time and size fitted linearly in N): about {seconds / 60:.1f} min "
              f"and {size / 1e9:.2f} GB on disk ({size / thesis.n_frames / 1e3:.3f} "
              "MB/1000 frames).\n")

        if not args.levels:
            return
        print("## zlib level (rewriting the shards above; N-weighted as the thesis plan)\n")
        print("| level | write us/frame | bytes/frame | read maps us/frame | thesis write "
              "time | thesis size |")
        print("|---|---|---|---|---|---|")
        for level in args.levels:
            stats = []
            for n, frames, _, _, root in rows:
                write = read = size = 0.0
                for entry in read_manifest(root)["shards"]:
                    arrays = read_shard(root / entry["file"])
                    target = root / f"level{level}.npz"
                    start = time.perf_counter()
                    write_shard(target, arrays, compresslevel=level)
                    write += time.perf_counter() - start
                    size += target.stat().st_size
                    start = time.perf_counter()
                    read_shard(target, ["maps"])
                    read += time.perf_counter() - start
                    target.unlink()
                stats.append((n, write / frames, size / frames, read / frames))
            columns = [np.array([s[i] for s in stats]) for i in (1, 2, 3)]
            write_total, size_total, _ = (per_n * _fit(ns, c, targets).sum() for c in columns)
            print(f"| {level} | {columns[0].mean() * 1e6:.0f} | {columns[1].mean():.0f} | "
                  f"{columns[2].mean() * 1e6:.0f} | {write_total / 60:.1f} min | "
                  f"{size_total / 1e9:.2f} GB |")


if __name__ == "__main__":
    main()
