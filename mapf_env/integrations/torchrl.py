"""TorchRL (0.15): mapf_env through `PettingZooWrapper` and TorchRL's multi-agent PPO recipe.

For example::

    from mapf_env.integrations.torchrl import make_env, train

    env = make_env(n_agents=4, max_cycles=128, seed=0)   # robots grouped under "agent"
    rows = train(n_agents=4, frames=40_000)              # one row per iteration

TorchRL's multi-agent PPO recipe (its "Multi-Agent Reinforcement Learning (PPO)" tutorial)
with TorchRL's own pieces only, none of ``sb3_ext``: a shared-parameter `MultiAgentMLP`
actor whose output `NormalParamExtractor` splits into loc and scale for a `TanhNormal` on the
[-1, 1] force box, a `MultiAgentMLP` critic (decentralised: IPPO; ``centralised_critic=True``:
MAPPO, the critic reads every robot's observation), a collector, GAE, `ClipPPOLoss` and a
`ReplayBuffer` with `SamplerWithoutReplacement` for the minibatches. Written for TorchRL 0.15,
where the tutorial's ``SyncDataCollector`` is ``torchrl.collectors.Collector``. Hyper-parameters
follow `sb3_ext.config.PPOConfig` (clip 0.2, γ 0.9, λ 0.9, 5 epochs, 2 minibatches,
gradient norm 0.5) with the faster learning rate 1e-3 of ``examples/train_ippo.py``.

One TorchRL frame is one environment step of the whole scene (``n_agents`` agent-steps).
TorchRL groups the robots ``agent_0 ... agent_{N-1}`` by their name into one group,
``"agent"``, so every tensor of the scene has a leading agent dimension (``("agent",
"observation")`` is ``[..., N, obs_dim]``). The wrapper turns every entry of a robot's info
into a float32 tensor under ``("agent", "info", key)`` (the flags ``on_goal``,
``in_collision``, ``episode_over`` and ``TimeLimit.truncated`` become 0.0/1.0); on the last
step of an episode (``("next", "done")`` True) ``("next", "agent", "info",
"metric_<name>")`` holds the episode's metrics of `mapf_env.metrics`, the same for every robot,
and that is where `train` reads agent success, episode success and collisions per agent.
The collector resets the env after that step; the reset's infos are the neutral ones (metrics
0.0, ``episode_over`` 0.0). The wrapper's defaults fit the task: ``done_on_any`` (True for a
parallel env) is exact because every robot's episode ends at the same step, and
``use_mask=False`` because no robot leaves early. With ``use_mask=True`` the mask would be False
for every robot at each episode's last step (PettingZoo empties ``env.agents`` after it, and
TorchRL's mask reads that list), though that step's rewards and metrics are there. Keep
``reset_infos`` at its default (True): with False TorchRL sees no info keys at all.

Needs torch and TorchRL (the ``distributed`` extra); ``import mapf_env`` does not import this
module, so the environment stays free of torch. ``examples/torchrl_ppo.py`` is the training
script on it.
"""


from __future__ import annotations

import math
import time

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss, ValueEstimators

import mapf_env

GROUP = "agent"
"""TorchRL's default group of the robots ``agent_0 ... agent_{N-1}`` (their name prefix)."""

REPORTED = ("agent_success", "episode_success", "collisions_per_agent")
"""The team metrics (`mapf_env.metrics.METRICS`) printed for every iteration."""


def make_env(n_agents: int, max_cycles: int, seed: int) -> PettingZooWrapper:
    """The navigation task as a TorchRL env (one scene, robots grouped under `GROUP`)."""
    env = PettingZooWrapper(env=mapf_env.parallel_env(n_agents=n_agents, max_cycles=max_cycles),
                            seed=seed)
    if list(env.group_map) != [GROUP]:  # guards the keys below against a TorchRL change
        raise RuntimeError(f"expected one TorchRL group {GROUP!r}, got {env.group_map}")
    return env


def make_modules(env: PettingZooWrapper, centralised_critic: bool, width: int = 128
                 ) -> tuple[ProbabilisticActor, TensorDictModule]:
    """The shared-parameter actor (TanhNormal on the action box) and critic of the recipe."""
    n_agents = len(env.group_map[GROUP])
    obs_dim = env.observation_spec[GROUP, "observation"].shape[-1]
    action_spec = env.full_action_spec_unbatched[GROUP, "action"]
    actor_net = nn.Sequential(
        MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=2 * action_spec.shape[-1],
                      n_agents=n_agents, centralised=False, share_params=True, depth=2,
                      num_cells=width, activation_class=nn.Tanh),
        NormalParamExtractor(),  # last dim -> loc and a positive scale
    )
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[(GROUP, "observation")],
                         out_keys=[(GROUP, "loc"), (GROUP, "scale")]),
        spec=action_spec, in_keys=[(GROUP, "loc"), (GROUP, "scale")],
        out_keys=[(GROUP, "action")], distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=True, log_prob_key=(GROUP, "action_log_prob"))
    critic_net = MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=1, n_agents=n_agents,
                               centralised=centralised_critic, share_params=True, depth=2,
                               num_cells=width, activation_class=nn.Tanh)
    critic = TensorDictModule(critic_net, in_keys=[(GROUP, "observation")],
                              out_keys=[(GROUP, "state_value")])
    return actor, critic


def episode_means(batch: TensorDictBase) -> dict[str, float]:
    """Mean team metrics of the episodes that ended in `batch` (NaN if none did).

    The metrics sit in the infos of each episode's last step, ``("next", "done")`` True; they
    are the same for every robot, so robot 0's are read.
    """
    done = batch["next", "done"].squeeze(-1)
    info = batch["next", GROUP, "info"]
    means = {"episodes": float(done.sum())}
    for name in REPORTED:
        values = info[f"metric_{name}"][done][:, 0]
        means[name] = float(values.mean()) if len(values) else math.nan
    return means


def train(n_agents: int = 4, frames: int = 40_000, seed: int = 0, max_cycles: int = 128,
          frames_per_batch: int = 1024, epochs: int = 5, minibatches: int = 2,
          learning_rate: float = 1e-3, centralised_critic: bool = False,
          target: float | None = None, verbose: bool = True) -> list[dict[str, float]]:
    """Train and return one row per iteration (frames, seconds, mean reward, metrics).

    `target`: stop after the first iteration whose episodes reach that mean agent success.
    """
    torch.manual_seed(seed)
    env = make_env(n_agents, max_cycles, seed)
    actor, critic = make_modules(env, centralised_critic)
    # auto_register_policy_transforms=False: the policy is not recurrent, needs no InitTracker
    collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=frames,
                          auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames_per_batch),
                          sampler=SamplerWithoutReplacement(),
                          batch_size=frames_per_batch // minibatches)
    loss = ClipPPOLoss(actor_network=actor, critic_network=critic, clip_epsilon=0.2,
                       entropy_coeff=1e-4, normalize_advantage=True,
                       normalize_advantage_exclude_dims=(-2,))  # per robot (dim -2)
    # the wrapper gives each robot its own reward/done/terminated: the group's keys
    loss.set_keys(reward=(GROUP, "reward"), action=(GROUP, "action"),
                  sample_log_prob=(GROUP, "action_log_prob"), value=(GROUP, "state_value"),
                  done=(GROUP, "done"), terminated=(GROUP, "terminated"))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.9, lmbda=0.9)
    optimizer = torch.optim.Adam(loss.parameters(), learning_rate)
    rows: list[dict[str, float]] = []
    start, collected = time.perf_counter(), 0
    for batch in collector:
        collected += batch.numel()
        with torch.no_grad():  # advantages and value targets, in place
            loss.value_estimator(batch, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)
        buffer.extend(batch.reshape(-1))
        for _ in range(epochs):
            for _ in range(minibatches):
                terms = loss(buffer.sample())
                total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
                optimizer.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss.parameters(), 0.5)
                optimizer.step()
        collector.update_policy_weights_()
        row = {"frames": collected, "seconds": time.perf_counter() - start,
               "reward": float(batch["next", GROUP, "reward"].mean()), **episode_means(batch)}
        rows.append(row)
        if verbose:
            print(" ".join(f"{key} {value:.3f}" if isinstance(value, float) else
                           f"{key} {value}" for key, value in row.items()), flush=True)
        if target is not None and row["agent_success"] >= target:
            break
    collector.shutdown()
    return rows
