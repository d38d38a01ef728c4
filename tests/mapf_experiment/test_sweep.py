"""The generalization sweep (mapf_experiment.sweep): seeds, lockstep batches, checks, videos."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
import torch

import mapf_env
from mapf_env.rollout import random_policy, run_episode
from mapf_experiment.controllers import (
    HeuristicBatchController,
    RandomBatchController,
    TrainedBatchController,
    controller_from_spec,
)
from mapf_experiment.sweep import (
    EVAL_SEED,
    METRIC_KEYS,
    check_disjoint,
    episode_seed,
    evaluate_sweep,
    training_seed_range,
)
from sb3_ext.config import PPOConfig
from sb3_ext.evaluate import evaluate
from sb3_ext.training import train
from tests.mapf_experiment.actors import SMALL_MAP, make_actor

SHORT = {"max_cycles": 24}
WM_OPTIONS = {"max_cycles": 24, "map_resolution": SMALL_MAP}


def _controller(kind: str):
    if kind == "random":
        return RandomBatchController(), SHORT
    if kind == "heuristic":
        return HeuristicBatchController(SHORT), SHORT
    layout, _, rest = kind.partition(":")
    encoder, _, h_mode = rest.partition(":")
    options = WM_OPTIONS if layout == "wm-mappo" else SHORT
    return TrainedBatchController(make_actor(layout, encoder), kind, h_mode or "real"), options


def _numbers(rows: list[dict]) -> np.ndarray:
    return np.array([[row[key] for key in METRIC_KEYS] for row in rows])


EXACT = ["random", "heuristic", "ippo", "mappo", "wm-mappo:pooled:real",
         "wm-mappo:pooled:zeros", "wm-mappo:conv:zeros"]


@pytest.mark.parametrize("kind", [*EXACT, "wm-mappo:conv:real"])
def test_deterministic_and_independent_of_the_batch_size(kind: str) -> None:
    controller, options = _controller(kind)
    runs = {b: evaluate_sweep(controller, (2, 5), 5, env_options=options, batch_scenes=b)
            for b in (1, 2, 5)}
    again = evaluate_sweep(controller, (2, 5), 5, env_options=options, batch_scenes=2)
    assert again == runs[2]  # deterministic
    first = runs[1]
    assert [(r["n_agents"], r["episode"], r["seed"]) for r in first] == [
        (n, i, episode_seed(EVAL_SEED, n, i)) for n in (2, 5) for i in range(5)]
    for rows in runs.values():
        if kind in EXACT:
            assert rows == first
        else:  # the conv encoder's h changes by float rounding with the batch size
            assert [r["seed"] for r in rows] == [r["seed"] for r in first]
            np.testing.assert_allclose(_numbers(rows), _numbers(first), rtol=1e-5, atol=1e-5)


def test_rows_hold_the_metrics_of_run_episode() -> None:
    heuristic = HeuristicBatchController(SHORT)
    actor = make_actor("ippo")
    trained = TrainedBatchController(actor, "ippo")
    env = mapf_env.parallel_env(n_agents=3, **SHORT)
    policies = {
        "random": (RandomBatchController(),
                   lambda seed: random_policy(np.random.default_rng(seed))),
        "heuristic": (heuristic, lambda seed: heuristic.heuristic.act_batch),
        "ippo": (trained, lambda seed: lambda obs: actor.act_inputs(obs, float64=True)),
    }
    for name, (controller, policy) in policies.items():
        rows = evaluate_sweep(controller, (3,), 4, env_options=SHORT, batch_scenes=4,
                              extra={"train_seed": 7})
        for row in rows:
            expected = run_episode(env, policy(row["seed"]), row["seed"])
            assert row == {"controller": name, "n_agents": 3, "episode": row["episode"],
                           "seed": row["seed"], **expected, "train_seed": 7}
    # the plain float32 path of sb3_ext.evaluate plays the same episodes (up to rounding)
    rows = evaluate_sweep(trained, (3,), 4, env_options=SHORT, batch_scenes=4)
    plain = evaluate(actor, "ippo", 3, [r["seed"] for r in rows], env_options=SHORT)
    np.testing.assert_allclose(_numbers(rows), _numbers(plain), rtol=1e-5, atol=1e-5)


def test_heuristic_beats_random_at_small_n() -> None:
    def success(controller) -> float:
        rows = evaluate_sweep(controller, (4,), 8, env_options={"max_cycles": 96})
        return float(np.mean([row["agent_success"] for row in rows]))

    heuristic, random = success(HeuristicBatchController()), success(RandomBatchController())
    assert heuristic >= random + 0.5 and heuristic >= 0.8


def test_world_model_ablations_change_the_episodes() -> None:
    actor = make_actor("wm-mappo")
    rows = {mode: evaluate_sweep(TrainedBatchController(actor, "wm", mode), (3,), 4,
                                 env_options=WM_OPTIONS, batch_scenes=4)
            for mode in ("real", "zeros", "shuffled")}
    real = _numbers(rows["real"])
    for mode in ("zeros", "shuffled"):
        assert [r["seed"] for r in rows[mode]] == [r["seed"] for r in rows["real"]]
        assert np.abs(_numbers(rows[mode]) - real).max() > 1e-3, mode
    shuffled = TrainedBatchController(actor, "wm", "shuffled")
    with pytest.raises(ValueError, match=r"batches of >= 2 scenes.*batch of 1"):
        evaluate_sweep(shuffled, (3,), 4, env_options=WM_OPTIONS, batch_scenes=1)
    with pytest.raises(ValueError, match=r"episodes=3 in batches of up to 2 scenes"):
        evaluate_sweep(shuffled, (3,), 3, env_options=WM_OPTIONS, batch_scenes=2)
    # 9 episodes in batches of up to 8: split 5 + 4, so shuffling always has a partner
    assert len(evaluate_sweep(shuffled, (2,), 9, env_options={**WM_OPTIONS, "max_cycles": 2},
                              batch_scenes=8)) == 9


class Recorder(RandomBatchController):
    """Random forces, counting the batches started and the steps acted."""

    def __init__(self) -> None:
        super().__init__("recorder")
        self.acted = 0

    def act(self, observations: Sequence[np.ndarray | None], maps: np.ndarray | None = None
            ) -> list[np.ndarray | None]:
        self.acted += 1
        return super().act(observations, maps)


def test_too_many_agents_fail_before_any_episode() -> None:
    controller = Recorder()
    # 200 robots pass the env's packing bound but sampling cannot place them; 300 do not
    for n_agents, reason in ((200, "could place only"), (300, "densest packing")):
        with pytest.raises(ValueError, match=rf"n_agents={n_agents} .*{reason}"):
            evaluate_sweep(controller, (2, n_agents), 2, env_options=SHORT)
    assert controller.acted == 0
    assert len(evaluate_sweep(controller, (2,), 1, env_options=SHORT)) == 1
    assert controller.acted > 0


def test_layout_mismatch_and_bad_input_are_refused(tmp_path: Path) -> None:
    ippo = TrainedBatchController(make_actor("ippo"), "ippo")
    with pytest.raises(ValueError, match=r"obs_dim=14, the env's have size 10"):
        evaluate_sweep(ippo, (2,), 1, env_options={"n_lidar_rays": 8})
    with pytest.raises(ValueError, match=r"encoder map_size=16 does not match .* 64"):
        evaluate_sweep(TrainedBatchController(make_actor("wm-mappo"), "wm"), (2,), 1)
    with pytest.raises(ValueError, match="h_mode must be one of"):
        TrainedBatchController(make_actor("wm-mappo"), "wm", "blind")
    random = RandomBatchController()
    bad = [({"agent_counts": ()}, "agent_counts must be a non-empty"),
           ({"agent_counts": (2, 0)}, "agent_counts must be a non-empty"),
           ({"agent_counts": (2, 2)}, "agent_counts must be distinct"),
           ({"episodes": 0}, r"episodes must be an int \[1, 999999\]"),
           ({"batch_scenes": 0}, "batch_scenes must be an int >= 1"),
           ({"seed": -1}, "seed must be an int >= 0"),
           ({"video_episodes": (3,)}, r"video_episodes must be episode indices in \[0, 2\)"),
           ({"video_episodes": (1,)}, "needs video_dir"),
           ({"extra": {"seed": 1}}, r"extra must not reuse the row keys \['seed'\]"),
           ({"env_options": {"n_agents": 3}}, "must not set n_agents"),
           ({"env_options": {"lidar_rnage": 1}}, r"n_agents=2 .*lidar_rnage")]
    for changes, message in bad:
        arguments = {"agent_counts": (2,), "episodes": 2, **changes}
        with pytest.raises(ValueError, match=message):
            evaluate_sweep(random, **arguments)
    not_a_controller = r"must be a mapf_experiment\.batch_controller\.Controller"
    with pytest.raises(ValueError, match=not_a_controller):
        evaluate_sweep(lambda obs: obs, (2,), 1)  # type: ignore[arg-type]
    rows = evaluate_sweep(random, np.array([2]), np.int64(1), env_options=SHORT)
    assert json.loads(json.dumps(rows)) == rows  # numpy ints in, plain JSON rows out


@pytest.fixture(scope="module")
def ippo_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    config = PPOConfig(algo="ippo", n_agents=3, n_envs=2, n_steps=8, total_steps=48,
                       checkpoint_every=0, env_options=SHORT)
    return train(config, tmp_path_factory.mktemp("runs") / "ippo", progress_bar=False).parent


def test_evaluation_seeds_are_disjoint_from_training_seeds(ippo_run: Path) -> None:
    config = PPOConfig(seed=3, total_steps=1000, n_envs=4)
    assert training_seed_range(config) == range(3, 1007)
    assert training_seed_range(config, resumed_steps=[5000]) == range(3, 5007)
    check_disjoint(config)
    check_disjoint(config, seed=0, agent_counts=(20,), episodes=10)  # 20_000_000 ...
    with pytest.raises(ValueError, match="overlap the run's training seeds"):
        check_disjoint(PPOConfig(seed=EVAL_SEED + 40 * 1_000_000 + 5), agent_counts=(20, 60))
    trained = controller_from_spec(ippo_run)
    rows = evaluate_sweep(trained, (2, 4), 2, env_options=SHORT)
    assert [r["controller"] for r in rows] == ["ippo"] * 4
    clashing = TrainedBatchController(trained.actor, "ippo", run_config=PPOConfig(
        seed=EVAL_SEED + 2 * 1_000_000 - 10, total_steps=100))  # trained on the N=2 seeds
    with pytest.raises(ValueError, match="overlap the run's training seeds"):
        evaluate_sweep(clashing, (2, 4), 2, env_options=SHORT)
    evaluate_sweep(clashing, (2, 4), 2, seed=EVAL_SEED + 1000, env_options=SHORT)


def test_videos_are_written_and_change_nothing(tmp_path: Path) -> None:
    options = {"max_cycles": 6, "render_resolution": 64}
    controller = HeuristicBatchController(options, name="runs/heuristic")
    plain = evaluate_sweep(controller, (2, 3), 2, env_options=options)
    rows = evaluate_sweep(controller, (2, 3), 2, env_options=options,
                          video_dir=tmp_path / "videos", video_episodes=[1])
    assert rows == plain
    written = sorted(p.name for p in (tmp_path / "videos").iterdir())
    assert [Path(name).stem for name in written] == ["runs_heuristic_n2_ep1",
                                                     "runs_heuristic_n3_ep1"]
    assert all(Path(name).suffix in (".mp4", ".gif") for name in written)
    assert all((tmp_path / "videos" / name).stat().st_size > 0 for name in written)


def test_a_trained_run_gives_the_same_rows_for_any_batch_size(ippo_run: Path) -> None:
    """Strict: every row equal for batch_scenes 1, 3 and 8 (each N: 8 episodes, 1..8 scenes)."""
    trained = controller_from_spec(ippo_run)
    runs = {b: evaluate_sweep(trained, (7, 30), 8, env_options=SHORT, batch_scenes=b)
            for b in (1, 3, 8)}
    assert len(runs[1]) == 16 and runs[3] == runs[1] and runs[8] == runs[1]
    # the episodes differ from each other, so equal rows are not a coincidence of constants
    assert len({row["return_per_agent"] for row in runs[1]}) == 16


def test_torch_threads_change_the_speed_only(ippo_run: Path) -> None:
    """The actor on 1 thread (default) or on torch's own 2: the same rows; 2 is restored."""
    one_thread = controller_from_spec(ippo_run)
    assert one_thread.torch_threads == 1
    torch_default = TrainedBatchController(one_thread.actor, "ippo", torch_threads=None)
    torch.set_num_threads(2)  # the module's fixture restores its own setting afterwards
    try:
        rows = evaluate_sweep(one_thread, (12,), 3, env_options=SHORT, batch_scenes=3)
        assert torch.get_num_threads() == 2
        assert evaluate_sweep(torch_default, (12,), 3, env_options=SHORT,
                              batch_scenes=3) == rows
    finally:
        torch.set_num_threads(1)
    with pytest.raises(ValueError, match="torch_threads must be None or an int >= 1"):
        TrainedBatchController(one_thread.actor, "ippo", torch_threads=0)
