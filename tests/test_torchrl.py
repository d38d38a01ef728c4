"""TorchRL as a way in: `PettingZooWrapper` on the navigation env and mapf_env.integrations.torchrl.

TorchRL builds its info spec from the reset infos, so these tests check that every info key of
the env reaches the TorchRL tensordict and that the episode metrics at a done step are the
env's own. Skipped without torchrl (it is no extra of the package).
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torchrl")
torch = pytest.importorskip("torch")

from torchrl.envs.libs.pettingzoo import PettingZooWrapper  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import mapf_env  # noqa: E402
from mapf_env.metrics import episode_metrics, own_metrics  # noqa: E402

N_AGENTS, MAX_CYCLES = 3, 8
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "torchrl_ppo.py"


def _wrapped() -> PettingZooWrapper:
    with warnings.catch_warnings():  # "tested with PettingZoo 1.24.3" (we have 1.27+)
        warnings.simplefilter("ignore", UserWarning)
        return PettingZooWrapper(
            env=mapf_env.parallel_env(n_agents=N_AGENTS, max_cycles=MAX_CYCLES))


def _example():
    """The installed module that examples/torchrl_ppo.py and the docs import."""
    from mapf_env.integrations import torchrl as integration

    return integration


def test_the_example_script_parses_its_options() -> None:
    import subprocess
    import sys

    result = subprocess.run([sys.executable, str(EXAMPLE), "--help"], capture_output=True,
                            text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    assert "--centralised-critic" in result.stdout


def test_wrapper_passes_check_env_specs() -> None:
    check_env_specs(_wrapped())


def test_one_group_holds_every_info_key_of_the_env() -> None:
    env = _wrapped()
    assert env.group_map == {"agent": [f"agent_{i}" for i in range(N_AGENTS)]}
    _, infos = mapf_env.parallel_env(n_agents=N_AGENTS).reset(seed=0)
    info_spec = env.observation_spec["agent", "info"]
    assert set(info_spec.keys()) == set(infos["agent_0"])
    assert all(spec.shape == (N_AGENTS,) for spec in info_spec.values())


def test_metrics_at_the_done_step_are_the_env_s_own() -> None:
    """20 random steps with auto-reset: two truncated episodes, replayed on a plain env."""
    env = _wrapped()
    td = env.rollout(20, auto_reset=False, tensordict=env.reset(seed=3),
                     break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)
    assert done.nonzero().flatten().tolist() == [MAX_CYCLES - 1, 2 * MAX_CYCLES - 1]
    info = td["next", "agent", "info"]
    assert info["episode_over"].any(-1).tolist() == done.tolist()
    assert (info["metric_episode_length"][done] == MAX_CYCLES).all()
    # the step after a done is the reset's: neutral metrics again
    assert (td["agent", "info", "episode_over"][MAX_CYCLES] == 0).all()
    assert (td["agent", "info", "metric_agent_success"][MAX_CYCLES] == 0).all()

    plain = mapf_env.parallel_env(n_agents=N_AGENTS, max_cycles=MAX_CYCLES)
    observations, _ = plain.reset(seed=3)
    np.testing.assert_array_equal(
        np.stack([observations[a] for a in plain.possible_agents]),
        td[0]["agent", "observation"].numpy())
    actions = td["agent", "action"].numpy()
    for t in range(MAX_CYCLES):
        *_, infos = plain.step({a: actions[t, i] for i, a in enumerate(plain.possible_agents)})
    last = MAX_CYCLES - 1
    for i, agent in enumerate(plain.possible_agents):
        for name, value in episode_metrics(infos[agent]).items():
            assert math.isclose(float(info[f"metric_{name}"][last, i]), value,
                                rel_tol=1e-6, abs_tol=1e-6), name
        for name, value in own_metrics(infos[agent]).items():
            assert math.isclose(float(info[f"agent_{name}"][last, i]), value,
                                rel_tol=1e-6, abs_tol=1e-6), name
    assert 0.0 <= float(info["metric_agent_success"][last, 0]) <= 1.0


def test_example_training_loop_runs_and_reports_metrics() -> None:
    rows = _example().train(n_agents=2, frames=64, max_cycles=16, frames_per_batch=32,
                            epochs=1, verbose=False)
    assert [row["frames"] for row in rows] == [32, 64]
    assert all(row["episodes"] == 2 for row in rows)  # 32 frames = two 16-step episodes
    assert all(0.0 <= row["agent_success"] <= 1.0 for row in rows)
    assert all(math.isfinite(row["reward"]) for row in rows)
