"""The demo: the heuristic controller and random actions on 20 robots, metrics and a video.

    python -m mapf_env.demo [--agents 20] [--episodes 3] [--seed 0] [--video outputs/demo.mp4]

The video path is checked before any episode runs; errors follow the shared contract
(`mapf_common.command_line`: one line on stderr, exit status 2).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
from collections.abc import Sequence

import numpy as np

from mapf_common.command_line import command
from mapf_env.heuristic import HeuristicController
from mapf_env.metrics import METRICS
from mapf_env.navigation_v0 import parallel_env
from mapf_env.rollout import random_policy, run_episode
from mapf_env.video import VIDEO, check_video_path, write_video


@command("mapf-env-demo", extras=(VIDEO,))
def main(argv: Sequence[str] | None = None) -> None:
    """Run the demo; see ``--help``. Returns the exit status (see `command`)."""
    parser = argparse.ArgumentParser(prog="mapf-env-demo", description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=20, help="number of robots")
    parser.add_argument("--episodes", type=int, default=3, help="episodes per controller")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--video", default="outputs/demo.mp4",
                        help="video of the heuristic's first episode (.mp4 or .gif)")
    args = parser.parse_args(argv)

    check_video_path(args.video)  # a bad suffix, a device, a FIFO, no imageio: before any work
    pathlib.Path(args.video).parent.mkdir(parents=True, exist_ok=True)
    env = parallel_env(n_agents=args.agents, render_mode="rgb_array")
    controllers = {"heuristic": HeuristicController(env.config).act_batch,
                   "random": random_policy(np.random.default_rng(args.seed))}
    print(f"{'controller':<10} {'episode':>7} " + " ".join(f"{c:>20}" for c in METRICS))
    for name, policy in controllers.items():
        for episode in range(args.episodes):
            frames: list[np.ndarray] | None = ([] if (name == "heuristic" and episode == 0)
                else None)
            metrics = run_episode(env, policy, seed=args.seed + episode, frames=frames)
            print(f"{name:<10} {episode:>7} " + " ".join(f"{metrics[c]:>20.3f}"
                                                          for c in METRICS))
            if frames is not None:
                path = write_video(frames, args.video, fps=env.metadata["render_fps"])
                print(f"{'':<10} wrote {path} ({len(frames)} frames)")


if __name__ == "__main__":
    sys.exit(main())
