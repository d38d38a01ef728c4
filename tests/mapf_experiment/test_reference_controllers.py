"""ORCA and the safety filter as sweep controllers, and in mapf-eval."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mapf_experiment.controllers import controller_from_spec
from mapf_experiment.reference_controllers import (
    FilteredBatchController,
    OrcaBatchController,
    SensorOrcaBatchController,
)
from mapf_experiment.sweep import evaluate_sweep


def _means(rows, metric: str) -> float:
    return float(np.mean([row[metric] for row in rows]))


@pytest.mark.parametrize("spec", ["orca", "orca-sensor"])
def test_orca_rows_do_not_depend_on_the_batch(spec: str) -> None:
    """Each scene has its own ORCA state, so batching scenes changes nothing."""
    one = evaluate_sweep(controller_from_spec(spec), (6,), 3, batch_scenes=1)
    three = evaluate_sweep(controller_from_spec(spec), (6,), 3, batch_scenes=3)
    assert one == three
    assert {row["controller"] for row in one} == {
        "orca (privileged)" if spec == "orca" else "orca (sensor-only)"}


def test_orca_beats_the_heuristic_on_collision_free_arrival() -> None:
    """The references order as they should at N = 20 (4 held-out episodes)."""
    rows = {spec: evaluate_sweep(controller_from_spec(spec), (20,), 4)
            for spec in ("orca", "orca-sensor", "heuristic")}
    orca, sensed, heuristic = (_means(rows[s], "agent_success_collision_free")
                               for s in ("orca", "orca-sensor", "heuristic"))
    assert orca >= 0.95
    assert orca >= sensed > heuristic
    assert _means(rows["orca"], "collisions_per_agent") < _means(
        rows["heuristic"], "collisions_per_agent")


def test_the_filtered_heuristic_collides_less_and_keeps_its_name() -> None:
    raw = evaluate_sweep(controller_from_spec("heuristic"), (20,), 4)
    filtered = evaluate_sweep(controller_from_spec("heuristic", filtered=True), (20,), 4)
    assert {row["controller"] for row in filtered} == {"heuristic + filter"}
    assert _means(filtered, "collisions_per_agent") < _means(raw, "collisions_per_agent")
    assert _means(filtered, "safe_rate") > _means(raw, "safe_rate")
    assert [row["seed"] for row in filtered] == [row["seed"] for row in raw]


def test_privileged_orca_needs_the_envs() -> None:
    controller = OrcaBatchController()
    import mapf_env

    env = mapf_env.parallel_env(n_agents=2)
    observations, _ = env.reset(seed=0)
    controller.check_env(env)
    controller.start([0])
    with pytest.raises(ValueError, match="reads the true state: act\\(\\) needs envs="):
        controller.act([np.stack(list(observations.values()))])
    assert controller.needs_envs and not SensorOrcaBatchController().needs_envs


def test_a_controller_must_be_checked_before_it_starts() -> None:
    with pytest.raises(RuntimeError, match=r"call check_env\(env\) before start\(\)"):
        SensorOrcaBatchController().start([0])
    with pytest.raises(ValueError, match="name must be a non-empty str"):
        SensorOrcaBatchController(name="")


def test_a_filtered_trained_actor_forwards_its_run(tmp_path: Path) -> None:
    """The filter keeps a trained actor's run config, so the sweep's seed check still runs."""
    from sb3_ext.config import PPOConfig
    from sb3_ext.training import train

    config = PPOConfig(algo="ippo", n_agents=3, n_envs=1, n_steps=16, total_steps=48,
                       checkpoint_every=0, env_options={"max_cycles": 16}, seed=3_000_000)
    run = train(config, tmp_path / "ippo", progress_bar=False).parent
    raw = controller_from_spec(run)
    filtered = controller_from_spec(run, filtered=True)
    assert isinstance(filtered, FilteredBatchController)
    assert filtered.run_config == raw.run_config
    assert filtered.name == f"{raw.name} + filter"
    rows = evaluate_sweep(filtered, (3,), 2)
    assert {row["controller"] for row in rows} == {f"{raw.name} + filter"}
    with pytest.raises(ValueError, match="overlap the run's training seeds"):
        evaluate_sweep(filtered, (3,), 2, seed=0)  # episode seeds 3,000,000 + i: training's


def test_mapf_eval_orca_and_filter(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from mapf_experiment.cli import eval_main

    assert eval_main(["orca", "--agents", "4", "--episodes", "2",
                      "--out", str(tmp_path / "orca")]) == 0
    assert "| orca (privileged) | 4 |" in capsys.readouterr().out
    assert eval_main(["heuristic", "--filter", "--agents", "4", "--episodes", "2",
                      "--out", str(tmp_path / "heuristic")]) == 0
    table = capsys.readouterr().out
    assert "| heuristic | 4 |" in table and "| heuristic + filter | 4 |" in table
    assert "safe rate" in table and "extra time (s)" in table
