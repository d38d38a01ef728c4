"""mapf_env.integrations.rllib: the mapf metrics callback, RLlib's render call, one PPO iteration.

Also: ``import mapf_env`` leaves Ray unimported, and examples/rllib_ppo.py (the script on the
module) parses its command line.

Skipped without RLlib (the ``distributed`` extra). Only `test_one_training_iteration` starts
Ray (about 15 s, mostly Ray's start-up).
"""

from __future__ import annotations

import math
import pathlib
import subprocess
import sys
from types import ModuleType

import numpy as np
import pytest

pytest.importorskip("ray.rllib")

import ray
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.rllib.utils.metrics.metrics_logger import MetricsLogger

import mapf_env
from mapf_env.metrics import DIAGNOSTIC_METRICS, METRICS, episode_metrics

EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "rllib_ppo.py"


@pytest.fixture(scope="module")
def example() -> ModuleType:
    """The installed module (what examples/rllib_ppo.py and the docs import)."""
    from mapf_env.integrations import rllib

    return rllib


def test_the_example_script_imports_the_module_and_parses_its_options() -> None:
    result = subprocess.run([sys.executable, str(EXAMPLE), "--help"], capture_output=True,
                            text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    assert "--iterations" in result.stdout


def _episode(seed: int, max_cycles: int, steps: int) -> tuple[MultiAgentEpisode, dict]:
    """`steps` random steps of a 2-agent mapf_env episode recorded as RLlib records them."""
    env = mapf_env.parallel_env(n_agents=2, max_cycles=max_cycles)
    observations, infos = env.reset(seed=seed)
    episode = MultiAgentEpisode()
    episode.add_env_reset(observations=observations, infos=infos)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        observations, rewards, terms, truncs, infos = env.step(actions)
        terms["__all__"], truncs["__all__"] = all(terms.values()), all(truncs.values())
        episode.add_env_step(observations, actions, rewards, infos=infos,
                             terminateds=terms, truncateds=truncs)
    return episode, infos


def test_callback_logs_the_mean_of_every_metric_over_episodes(example: ModuleType) -> None:
    logger = MetricsLogger()
    callback = example.MapfMetricsCallback()
    ends = []
    for seed in (0, 1, 2):
        episode, infos = _episode(seed, max_cycles=4, steps=4)
        assert episode.is_done
        callback.on_episode_end(episode=episode, metrics_logger=logger, env_index=0)
        ends.append(episode_metrics(infos["agent_0"]))
    for name in (*METRICS, *DIAGNOSTIC_METRICS):
        expected = np.mean([end[name] for end in ends])
        assert logger.peek(f"mapf/{name}") == pytest.approx(expected), name
    # the episodes differ, so a mean of one episode's value would fail somewhere
    assert len({end["return_per_agent"] for end in ends}) == 3


def test_callback_refuses_an_episode_the_env_did_not_end(example: ModuleType) -> None:
    episode, _ = _episode(0, max_cycles=10, steps=3)
    with pytest.raises(ValueError, match="episode_over is False"):
        example.MapfMetricsCallback().on_episode_end(episode=episode,
                                                     metrics_logger=MetricsLogger(), env_index=0)
    with pytest.raises(ValueError, match="new API stack"):
        example.MapfMetricsCallback().on_episode_end(episode=episode, env_index=0)


def test_parallel_pettingzoo_env_render_returns_the_frame() -> None:
    """RLlib's wrapper calls ``par_env.render(self.render_mode)`` (None on the wrapper)."""
    env = mapf_env.parallel_env(n_agents=3, render_mode="rgb_array", render_resolution=96)
    wrapped = ParallelPettingZooEnv(env)
    wrapped.reset(seed=0)
    frame = wrapped.render()
    assert frame.shape == (96, 96, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame, env.render())


def test_one_training_iteration_reports_the_mapf_metrics(example: ModuleType) -> None:
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        example.register()
        config = example.ppo_config(n_agents=2, max_cycles=16, train_batch_size=256,
                                    minibatch_size=64, num_epochs=1)
        algo = config.build_algo()
        try:
            result = algo.train()
        finally:
            algo.stop()
    finally:
        ray.shutdown()
    runners = result["env_runners"]
    assert runners["num_episodes"] >= 256 // 16  # 16-step episodes, all ended by the env
    for name in ("episode_success", "agent_success"):
        value = runners[f"mapf/{name}"]
        assert math.isfinite(value) and 0.0 <= value <= 1.0, (name, value)
    assert runners["mapf/makespan"] == pytest.approx(16.0)  # nobody on goal at the end
    assert runners["mapf/return_per_agent"] == pytest.approx(runners["episode_return_mean"] / 2)
    assert "agent_success" in example.iteration_line(result)
