"""Multi-agent PPO with TorchRL on `PettingZooWrapper(mapf_env.parallel_env(...))`.

    python examples/torchrl_ppo.py --agents 4 --frames 40000 --seed 0

TorchRL's multi-agent PPO recipe (its "Multi-Agent Reinforcement Learning (PPO)" tutorial)
with TorchRL's own pieces only, none of ``sb3_ext``: a shared-parameter `MultiAgentMLP`
actor whose output `NormalParamExtractor` splits into loc and scale for a `TanhNormal` on the
[-1, 1] force box, a `MultiAgentMLP` critic (decentralised: IPPO; ``--centralised-critic``:
MAPPO, the critic reads every robot's observation), a collector, GAE, `ClipPPOLoss` and a
`ReplayBuffer` with `SamplerWithoutReplacement` for the minibatches. Written for TorchRL 0.15,
where the tutorial's ``SyncDataCollector`` is ``torchrl.collectors.Collector``. Hyper-parameters
follow `sb3_ext.config.PPOConfig` (clip 0.2, γ 0.9, λ 0.9, 5 epochs, 2 minibatches,
gradient norm 0.5) with the faster learning rate 1e-3 of ``examples/train_ippo.py``.

One TorchRL frame is one environment step of the whole scene (``--agents`` agent-steps).
TorchRL groups the robots ``agent_0 ... agent_{N-1}`` by their name into one group,
``"agent"``, so every tensor of the scene has a leading agent dimension (``("agent",
"observation")`` is ``[..., N, obs_dim]``). The wrapper turns every entry of a robot's info
into a float32 tensor under ``("agent", "info", key)`` (the flags ``on_goal``,
``in_collision``, ``episode_over`` and ``TimeLimit.truncated`` become 0.0/1.0); on the last
step of an episode (``("next", "done")`` True) ``("next", "agent", "info",
"metric_<name>")`` holds the episode's metrics of `mapf_env.metrics`, the same for every robot,
and that is where this script reads agent success, episode success and collisions per agent.
The collector resets the env after that step; the reset's infos are the neutral ones (metrics
0.0, ``episode_over`` 0.0). The wrapper's defaults fit the task: ``done_on_any`` (True for a
parallel env) is exact because every robot's episode ends at the same step, and
``use_mask=False`` because no robot leaves early. With ``use_mask=True`` the mask would be False
for every robot at each episode's last step (PettingZoo empties ``env.agents`` after it, and
TorchRL's mask reads that list), though that step's rewards and metrics are there. Keep
``reset_infos`` at its default (True): with False TorchRL sees no info keys at all.

Each line printed is one iteration (one collected batch and its PPO update): frames so far,
wall time, the mean reward per agent-step of the batch and the mean metrics of the episodes
that ended in the batch (the stochastic training policy, not a held-out evaluation).

**Measured** (2026-12-15, this shared 2-core CPU, ``OMP_NUM_THREADS=1``, torchrl 0.15.0,
torch 2.13 CPU), ``python examples/torchrl_ppo.py --agents 4 --frames 30720 --seed S``:

| seed | first iteration with agent success ≥ 0.9 | at 30,720 frames (agent / episode success) |
|---|---|---|
| 0 | 20,480 frames (81,920 agent-steps), 1.7 min: 0.97 | 1.00 / 1.00 after 2.2 min |
| 1 | 20,480 frames, 1.9 min: 0.91 (0.84–0.97 after) | 1.00 / 1.00 after 3.5 min |

Training episodes with the stochastic policy, 8–12 per iteration, so single iterations are
noisy. The whole run is about 150–250 frames/s here, most of it TorchRL's wrapper: a random
policy through `PettingZooWrapper` steps about 170 frames/s, the bare env about 3,900 (the
wrapper converts every info entry of every robot to a tensor, one call each).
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
