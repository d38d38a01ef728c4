"""The training diagnosis (sb3_ext.diagnostics): every term, checked on scenes with known values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mapf_env.metrics import DIAGNOSTIC_METRICS, METRICS
from sb3_ext.config import PPOConfig
from sb3_ext.diagnostics import (
    DIAGNOSTICS_FILE,
    TrainingDiagnostics,
    read_diagnostics,
    rollout_statistics,
    write_diagnostics,
)
from sb3_ext.training import train

UPDATE_KEYS = ("train/value_loss", "train/explained_variance", "train/entropy_loss",
               "train/approx_kl", "train/clip_fraction", "train/policy_gradient_loss")
ROLLOUT_KEYS = ("diag/advantage_std", "diag/advantage_abs_mean", "diag/return_mean",
                "diag/return_std", "diag/value_mean", "diag/reward_mean", "diag/reward_std",
                "diag/action_norm", "diag/log_std")


class _KeepBuffer(TrainingDiagnostics):
    """Also keeps a copy of each rollout's buffer arrays, to check the recorded statistics."""

    def __init__(self, csv_path: Path) -> None:
        super().__init__(csv_path)
        self.buffers: list[dict[str, np.ndarray]] = []

    def _on_rollout_end(self) -> None:
        buffer = self.model.rollout_buffer
        self.buffers.append({name: np.array(getattr(buffer, name)) for name in
                             ("advantages", "returns", "values", "rewards", "actions")})
        super()._on_rollout_end()


def _train(out: Path, steps_rollouts: int = 3, callbacks=None, **env_options) -> PPOConfig:
    config = PPOConfig(n_agents=2, n_envs=2, n_steps=16, total_steps=steps_rollouts * 64,
                       checkpoint_every=0, env_options=env_options)
    train(config, out, progress_bar=False, callbacks=callbacks)
    return config


def test_every_episode_term_on_a_scene_whose_terms_are_known(tmp_path: Path) -> None:
    # goal_radius covers the whole world, so every robot is on its goal after step 1: each
    # episode lasts one step, earns goal_reward and team_reward, and no progress counts
    _train(tmp_path, goal_radius=3.0, progress_weight=0.0, goal_reward=3.0, team_reward=5.0)
    rows = read_diagnostics(tmp_path / DIAGNOSTICS_FILE)
    assert len(rows) == 3 and [row["timesteps"] for row in rows] == [64, 128, 192]
    for row in rows:
        assert row["mapf/episodes"] == 32  # 16 steps x 2 scenes, one episode each
        assert row["mapf/return_goal"] == 3.0 and row["mapf/return_team"] == 5.0
        assert row["mapf/return_progress"] == 0.0
        assert row["mapf/return_per_agent"] == pytest.approx(8.0 + row["mapf/return_collision"])
        assert row["mapf/agent_success"] == 1.0 and row["mapf/episode_success"] == 1.0
        assert row["mapf/makespan"] == 1.0
        # the field's safety metrics reach TensorBoard too (mapf_env.metrics.SAFETY_METRICS)
        assert row["mapf/finish_rate"] == 1.0
        assert row["mapf/safe_rate"] == pytest.approx(1.0 - row["mapf/collision_rate"])


def test_collision_term_and_contacts_in_a_crowded_scene(tmp_path: Path) -> None:
    recorder = _KeepBuffer(tmp_path / "copy.csv")
    # 36 robots in a small square touch often; the collision term is weight x contact steps
    config = PPOConfig(n_agents=36, n_envs=1, n_steps=16, total_steps=2 * 576,
                       checkpoint_every=0,
                       env_options={"half_size": 0.35, "spawn_separation": 0.05, "max_cycles": 8,
                                    "collision_reward": -0.5, "goal_radius": 0.01})
    train(config, tmp_path / "run", progress_bar=False, callbacks=[recorder])
    rows = read_diagnostics(tmp_path / "run" / DIAGNOSTICS_FILE)
    assert len(rows) == 2
    for row, buffer in zip(rows, recorder.buffers, strict=True):
        assert row["mapf/collisions_per_agent"] > 0
        assert row["mapf/return_collision"] == pytest.approx(
            -0.5 * row["mapf/collisions_per_agent"])
        assert 0 < row["mapf/contacts_per_agent"] <= row["mapf/collisions_per_agent"]
        assert 0 <= row["mapf/safe_rate"] < 1  # some robots touched another
        terms = sum(row[f"mapf/return_{t}"] for t in ("progress", "collision", "goal", "team"))
        assert terms == pytest.approx(row["mapf/return_per_agent"])
        expected = rollout_statistics(**buffer)
        for key, value in expected.items():
            assert row[key] == pytest.approx(value, rel=1e-6), key
        assert expected["diag/advantage_std"] > 0
    # the copy the extra callback wrote is the same table (same rows, same values)
    assert read_diagnostics(tmp_path / "copy.csv") == rows


def test_every_column_is_written_and_resume_drops_rows_past_the_resume_point(
        tmp_path: Path) -> None:
    _train(tmp_path, steps_rollouts=2, max_cycles=16)
    path = tmp_path / DIAGNOSTICS_FILE
    rows = read_diagnostics(path)
    columns = set(rows[-1])
    expected = {"timesteps", *UPDATE_KEYS, *ROLLOUT_KEYS, "mapf/episodes",
                *(f"mapf/{name}" for name in (*METRICS, *DIAGNOSTIC_METRICS))}
    assert expected <= columns, sorted(expected - columns)
    assert all(key in row for row in rows for key in UPDATE_KEYS)  # each row has its update
    # a crash after the last save trained a rollout that the resume trains again
    write_diagnostics(path, [*rows, {**rows[-1], "timesteps": 10_000.0}])
    _train(tmp_path, steps_rollouts=3, max_cycles=16)
    resumed = read_diagnostics(path)
    assert [row["timesteps"] for row in resumed] == [64, 128, 192]
    assert resumed[:2] == rows


def test_rollout_statistics_of_known_arrays() -> None:
    stats = rollout_statistics(advantages=np.array([[1.0, -1.0], [3.0, -3.0]]),
                               returns=np.array([[2.0], [4.0]]), values=np.array([1.0, 2.0]),
                               rewards=np.array([0.0, -1.0]),
                               actions=np.array([[[3.0, 0.0]], [[0.6, 0.8]]]))
    assert stats["diag/advantage_std"] == pytest.approx(np.sqrt(5.0))
    assert stats["diag/advantage_abs_mean"] == 2.0
    assert stats["diag/return_mean"] == 3.0 and stats["diag/return_std"] == 1.0
    assert stats["diag/value_mean"] == 1.5
    assert stats["diag/reward_mean"] == -0.5 and stats["diag/reward_std"] == 0.5
    assert stats["diag/action_norm"] == pytest.approx(1.0)  # (3, 0) is clipped to (1, 0)


def test_a_foreign_csv_is_refused_naming_the_cell(tmp_path: Path) -> None:
    path = tmp_path / DIAGNOSTICS_FILE
    path.write_text("timesteps,mapf/agent_success\n64,high\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r"line 2.*mapf/agent_success.*'high'"):
        read_diagnostics(path)
