"""Multi-agent PPO with TorchRL on `PettingZooWrapper(mapf_env.parallel_env(...))`.

    python examples/torchrl_ppo.py --agents 4 --frames 40000 --seed 0

The command line of `mapf_env.integrations.torchrl` (TorchRL's multi-agent PPO recipe with
TorchRL's own pieces only; ``--centralised-critic``: MAPPO). Its docstring says how TorchRL
sees the env (one frame is one step of the whole scene; the robots form one group "agent";
where the episode metrics are). Each line printed is one iteration (one collected batch and
its PPO update): frames so far, wall time, the mean reward per agent-step of the batch and
the mean metrics of the episodes that ended in the batch (the stochastic training policy, not
a held-out evaluation).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from mapf_env.integrations.torchrl import train


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the command line and train."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=4)
    parser.add_argument("--frames", type=int, default=40_000,
                        help="environment steps of the scene (one frame = --agents agent-steps)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-cycles", type=int, default=128)
    parser.add_argument("--frames-per-batch", type=int, default=1024)
    parser.add_argument("--centralised-critic", action="store_true",
                        help="MAPPO: the critic reads every robot's observation")
    parser.add_argument("--target", type=float, default=None,
                        help="stop once an iteration's episodes reach this agent success")
    args = parser.parse_args(argv)
    train(args.agents, args.frames, args.seed, args.max_cycles, args.frames_per_batch,
          centralised_critic=args.centralised_critic, target=args.target)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
