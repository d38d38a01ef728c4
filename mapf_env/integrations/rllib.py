"""RLlib (new API stack, 2.61): parameter-shared PPO on mapf_env with the mapf episode metrics.

For example::

    from mapf_env.integrations.rllib import ppo_config, register

    register()                                   # ParallelPettingZooEnv(parallel_env(**config))
    algo = ppo_config(n_agents=4).build_algo()   # one shared RLModule + MapfMetricsCallback
    print(algo.train()["env_runners"]["mapf/agent_success"])

One RLModule ("shared") drives every robot of ``ParallelPettingZooEnv(mapf_env.parallel_env())``.
RLlib by itself reports only returns and lengths; `MapfMetricsCallback` adds the team metrics
of `mapf_env.metrics` (`METRICS` and `DIAGNOSTIC_METRICS`) to every result as
``result["env_runners"]["mapf/<name>"]``: the mean over the episodes that ended in the
iteration (at most the last ``metrics_num_episodes_for_smoothing``, 100), as RLlib's own
``episode_return_mean``.

Needs Ray's RLlib (the ``distributed`` extra); ``import mapf_env`` does not import this module,
so the environment stays free of Ray. ``examples/rllib_ppo.py`` is the training script on it.
"""


from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.env.env_runner import EnvRunner
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.rllib.utils.metrics.metrics_logger import MetricsLogger
from ray.tune.registry import register_env

import mapf_env
from mapf_env.metrics import DIAGNOSTIC_METRICS, METRICS, episode_metrics

ENV_NAME = "mapf_env_parallel"
"""The name under which `register` makes the env known to RLlib."""

MODULE_ID = "shared"
"""The one RLModule (policy) every agent maps to: parameter sharing."""

LOGGED_METRICS: tuple[str, ...] = (*METRICS, *DIAGNOSTIC_METRICS)
"""The team metrics the callback logs, each as ``"mapf/<name>"``."""


def mapf_metric_values(last_infos: Mapping[str, Mapping[str, Any]]) -> dict[str, float]:
    """``{"mapf/<name>": value}`` for `LOGGED_METRICS`, from the infos of an episode's last step.

    The team metrics are the same in every agent's info, so one agent's is read.

    Raises:
        ValueError: If the infos hold no episode metrics (``episode_over`` False): the episode
            was cut by something other than the env, or a wrapper dropped the infos.
    """
    if not last_infos:
        raise ValueError("the episode's last step has no agent infos to read the metrics from")
    agent, info = next(iter(last_infos.items()))
    metrics = episode_metrics(info)
    if metrics is None:
        raise ValueError(f"{agent}'s info at the episode's last step holds no mapf metrics "
                         "(episode_over is False): only episodes that mapf_env itself ended "
                         "carry them")
    return {f"mapf/{name}": float(metrics[name]) for name in LOGGED_METRICS}


class MapfMetricsCallback(RLlibCallback):
    """Logs the mapf episode metrics once per finished episode (RLlib's new API stack).

    Each metric of `LOGGED_METRICS` goes to the EnvRunner's metrics logger as
    ``"mapf/<name>"`` with a mean reduce and the window RLlib uses for ``episode_return_mean``
    (``metrics_num_episodes_for_smoothing`` split over the EnvRunners), so that it shows in
    ``result["env_runners"]`` next to RLlib's episode statistics and is reduced alike: the
    mean over the iteration's finished episodes (RLlib 2.61 clears a mean at each reduce;
    with several EnvRunners it is the mean of their means).
    """

    def on_episode_end(self, *, episode: MultiAgentEpisode,
                       metrics_logger: MetricsLogger | None = None,
                       env_runner: EnvRunner | None = None, **kwargs: Any) -> None:
        """Read the last step's infos of `episode` and log their team metrics.

        Raises:
            ValueError: Without a metrics logger (the old API stack passes none) or when the
                infos hold no metrics (see `mapf_metric_values`).
        """
        if metrics_logger is None:
            raise ValueError("MapfMetricsCallback needs RLlib's new API stack (a metrics_logger "
                             "in on_episode_end)")
        values = mapf_metric_values(episode.get_infos(-1))
        episodes = 100
        runners = 1
        if env_runner is not None:
            episodes = env_runner.config.metrics_num_episodes_for_smoothing
            runners = env_runner.config.num_env_runners or 1
        metrics_logger.log_dict(values, reduce="mean", window=max(1, math.ceil(episodes / runners)))


def register(name: str = ENV_NAME) -> None:
    """Register ``ParallelPettingZooEnv(mapf_env.parallel_env(**env_config))`` as `name`."""
    register_env(name, lambda env_config: ParallelPettingZooEnv(
        mapf_env.parallel_env(**env_config)))


def ppo_config(*, n_agents: int = 4, max_cycles: int = 128, seed: int = 0,
               num_env_runners: int = 0, train_batch_size: int = 2048,
               minibatch_size: int = 2048, num_epochs: int = 5, lr: float = 1e-3,
               gamma: float = 0.9, lambda_: float = 0.9) -> PPOConfig:
    """PPO with one RLModule shared by all agents, on the registered env, with the callback.

    Call `register` first. `train_batch_size` counts env steps per learner, each of which
    gives `n_agents` samples to the shared module; `minibatch_size` counts those samples
    but RLlib requires it to be at most `train_batch_size` (the defaults: 2048 env steps,
    8192 samples in 4 minibatches). The defaults follow ``sb3_ext``'s learning check (thesis
    Table 5.1's gamma, lambda and epochs, lr 1e-3) rather than RLlib's (gamma 0.99, lr 5e-5,
    4000-step batches), which learn this task far slower.
    """
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config={"n_agents": n_agents, "max_cycles": max_cycles})
        .multi_agent(policies={MODULE_ID},
                     policy_mapping_fn=lambda agent_id, episode, **kwargs: MODULE_ID)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={MODULE_ID: RLModuleSpec()}))
        .env_runners(num_env_runners=num_env_runners)
        .training(train_batch_size_per_learner=train_batch_size, minibatch_size=minibatch_size,
                  num_epochs=num_epochs, lr=lr, gamma=gamma, lambda_=lambda_)
        .callbacks(MapfMetricsCallback)
        .debugging(seed=seed)
    )


def iteration_line(result: Mapping[str, Any]) -> str:
    """One line of a training result: iteration, env steps so far, time, mapf metrics."""
    runners = result["env_runners"]
    metrics = "  ".join(f"{name} {runners.get(f'mapf/{name}', math.nan):.3f}"
                        for name in ("agent_success", "episode_success", "collisions_per_agent"))
    return (f"iter {int(result['training_iteration']):3d}  "
            f"env steps {int(runners['num_env_steps_sampled_lifetime']):7d}  "
            f"time {result['time_total_s']:6.1f} s  {metrics}")
