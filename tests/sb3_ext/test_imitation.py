"""The imitation warm start (`sb3_ext.imitation`): returns, DAgger's bookkeeping, the fit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch as th

from mapf_env.heuristic import HeuristicController
from sb3_ext import cli, imitation
from sb3_ext.builder import build_ppo
from sb3_ext.config import PPOConfig
from sb3_ext.imitation import (
    MEAN_BOUND,
    collect,
    discounted_returns,
    make_teacher,
    return_horizon,
    warm_start,
)
from sb3_ext.loading import load_actor
from sb3_ext.runs import MODEL_FILE, WARM_START_FILE, model_timesteps, read_run
from sb3_ext.training import build_env, train

N, SCENES = 4, 2
ROLLOUT = 128 * SCENES * N


def _config(**changes) -> PPOConfig:
    options = {"n_agents": N, "n_envs": SCENES, "total_steps": ROLLOUT, "checkpoint_every": 0,
               **changes}
    return PPOConfig(**options)


def _model(config: PPOConfig):
    env, venv = build_env(config, None, config.seed)
    return build_ppo(config, env, venv), env, venv


def test_discounted_returns_match_a_direct_sum() -> None:
    rng = np.random.default_rng(0)
    rewards = rng.normal(size=(7, 3)).astype(np.float32)
    dones = (rng.random((7, 3)) < 0.3).astype(np.float32)
    gamma = 0.8
    expected = np.zeros_like(rewards)
    for e in range(3):
        for t in range(7):
            total, weight = 0.0, 1.0
            for k in range(t, 7):
                total += weight * rewards[k, e]
                if dones[k, e]:
                    break
                weight *= gamma
            expected[t, e] = total
    np.testing.assert_allclose(discounted_returns(rewards, dones, gamma), expected, rtol=1e-5,
                               atol=1e-6)


def test_return_horizon_cuts_the_cut_off_returns_but_at_most_half_a_round() -> None:
    assert return_horizon(0.9, 1000) == 30
    assert return_horizon(0.99, 1000) == 300
    assert return_horizon(0.99, 100) == 50
    assert return_horizon(1.0, 100) == 50


def test_an_unknown_teacher_is_refused_in_one_line() -> None:
    with pytest.raises(ValueError, match=r"imitation_teacher must be one of \['orca-sensor', "
                                         r"'heuristic'\] or None, got 'rvo'"):
        _config(imitation_teacher="rvo")
    with pytest.raises(ValueError, match="imitation_teacher"):
        make_teacher("rvo", _config().navigation_for(N))
    with pytest.raises(ValueError, match=r"imitation_rounds=0 is out of range"):
        _config(imitation_teacher="heuristic", imitation_rounds=0)


class _SpyTeacher:
    """The heuristic, recording every label it gave and every action it was told ran."""

    def __init__(self, config) -> None:
        self.heuristic = HeuristicController(config)
        self.labels: list[np.ndarray] = []
        self.executed_actions: list[np.ndarray] = []
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def label(self, observations: np.ndarray) -> np.ndarray:
        self.labels.append(self.heuristic.act_batch(observations))
        return self.labels[-1]

    def executed(self, actions: np.ndarray) -> None:
        self.executed_actions.append(np.array(actions))


def test_dagger_rounds_are_driven_by_the_policy_and_labelled_by_the_teacher() -> None:
    config = _config()
    model, env, venv = _model(config)
    teacher = _SpyTeacher(config.navigation_for(N))
    local = venv.slices["local"]
    taught = collect(env, model, teacher, local, 40, student_drives=False, gamma=0.9)
    assert teacher.executed_actions == []  # the teacher drove: nothing to tell it
    driven = collect(env, model, teacher, local, 40, student_drives=True, gamma=0.9)
    assert teacher.resets == 2 and len(teacher.executed_actions) == 40
    # what ran is the policy's deterministic action on the same rows, not the teacher's label
    first_rows = driven.observations[:SCENES * N]  # step 0 is left out: these are step 1
    student = model.predict(first_rows, deterministic=True)[0]
    np.testing.assert_allclose(teacher.executed_actions[1], student, atol=1e-6)
    assert not np.allclose(teacher.executed_actions[1], teacher.labels[41])
    # the labels kept are the teacher's own, for exactly the kept rows
    np.testing.assert_allclose(driven.actions[:SCENES * N], teacher.labels[41])
    # step 0 (no previous scan) and the last return_horizon steps are left out
    kept_steps = 40 - 1 - return_horizon(0.9, 40)
    assert len(taught) == len(driven) == kept_steps * SCENES * N


def _imitation_error(model, teacher_config, observations: np.ndarray) -> float:
    labels = HeuristicController(teacher_config).act_batch(observations)
    actions = model.predict(observations, deterministic=True)[0]
    return float(np.mean((actions - labels) ** 2))


def test_the_warm_start_makes_the_policy_act_like_its_teacher() -> None:
    config = _config(imitation_teacher="heuristic")
    model, env, venv = _model(config)
    nav = config.navigation_for(N)
    held_out = collect(env, model, make_teacher("heuristic", nav), venv.slices["local"], 60,
                       False, 0.9).observations
    before = _imitation_error(model, nav, held_out)
    done = warm_start(model, env, venv.slices["local"], nav, teacher="heuristic", steps=150,
                      rounds=2, epochs=20, log_std=-1.0, seed=0)
    after = _imitation_error(model, nav, held_out)
    assert after < 0.2 * before, (before, after)
    assert done.rounds == 2 and len(done.action_error) == 2
    at_most = 2 * (150 - 1 - return_horizon(0.9, 150)) * SCENES * N  # less a reset's steps
    assert 0.9 * at_most <= done.samples <= at_most
    with th.no_grad():  # the std head was fitted to the asked log-std
        obs = th.as_tensor(held_out)
        latent = model.policy.mlp_extractor.forward_actor(model.policy.extract_features(
            obs, model.policy.pi_features_extractor))
        log_std = model.policy.log_std_net(latent)
        mean = model.policy.action_net(latent)
    assert abs(float(log_std.mean()) + 1.0) < 0.3
    assert float(mean.abs().max()) < MEAN_BOUND + 1.0  # no saturated means (PPO's NaN)


def test_a_warm_start_is_reproducible() -> None:
    weights = []
    for _ in range(2):
        config = _config(imitation_teacher="orca-sensor", seed=3)
        model, env, venv = _model(config)
        warm_start(model, env, venv.slices["local"], config.navigation_for(N),
                   teacher="orca-sensor", steps=60, rounds=2, epochs=2, log_std=-1.0, seed=3)
        weights.append([p.detach().clone() for p in model.policy.parameters()])
    assert all(th.equal(a, b) for a, b in zip(*weights, strict=True))


def test_train_warm_starts_a_fresh_run_once_and_records_it(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    calls = []
    real = imitation.warm_start

    def counted(*args, **kwargs):
        calls.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr("sb3_ext.training.warm_start", counted)
    config = _config(imitation_teacher="orca-sensor", imitation_steps=400,
                     imitation_rounds=2, imitation_epochs=1, checkpoint_every=ROLLOUT)
    out = tmp_path / "run"
    train(config, out, progress_bar=False)
    record = json.loads((out / WARM_START_FILE).read_text())
    assert record["teacher"] == "orca-sensor" and record["rounds"] == 2
    assert calls[0]["steps"] == 400 // (SCENES * N)  # vec-env steps: agent-steps / robots
    assert (out / MODEL_FILE).is_file()
    warm = out / "checkpoints" / "ppo_0_steps.zip"  # the warm-started policy, before PPO
    assert model_timesteps(warm) == 0
    warm_actor, final_actor = load_actor(warm).actor, load_actor(out / MODEL_FILE).actor
    held_out = np.random.default_rng(0).uniform(0, 0.1, (8, warm_actor.obs_dim))
    assert not np.allclose(warm_actor(held_out), final_actor(held_out))  # PPO trained on
    train(_config(imitation_teacher="orca-sensor", imitation_steps=400, imitation_rounds=2,
                  imitation_epochs=1, checkpoint_every=ROLLOUT, total_steps=2 * ROLLOUT),
          out, progress_bar=False)  # resumed from its checkpoint: no second warm start
    assert len(calls) == 1
    with pytest.raises(ValueError, match="imitation_rounds"):  # a resume with another recipe
        train(_config(imitation_teacher="orca-sensor", imitation_steps=400,
                      imitation_rounds=3, imitation_epochs=1, total_steps=3 * ROLLOUT),
              out, progress_bar=False)


def test_a_run_killed_after_its_warm_start_resumes_from_it(tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    config = _config(imitation_teacher="heuristic", imitation_steps=400, imitation_rounds=1,
                     imitation_epochs=1, checkpoint_every=0)
    out = tmp_path / "run"
    train(config, out, progress_bar=False)
    (out / MODEL_FILE).unlink()  # as if killed during PPO's first rollout
    monkeypatch.setattr("sb3_ext.training.warm_start", None)  # a second warm start would fail
    train(config, out, progress_bar=False)
    assert model_timesteps(out / MODEL_FILE) == ROLLOUT
    assert read_run(out)["resumes"][0]["num_timesteps"] == 0


def test_a_run_without_a_teacher_writes_no_warm_start(tmp_path: Path) -> None:
    train(_config(), tmp_path / "run", progress_bar=False)
    assert not (tmp_path / "run" / WARM_START_FILE).exists()


def test_mapf_train_takes_the_imitation_options() -> None:
    args = cli.build_parser().parse_args(["--out", "x", "--imitate", "orca-sensor",
                                          "--imitation-steps", "1000",
                                          "--imitation-rounds", "2"])
    config = cli.build_config(args)
    assert (config.imitation_teacher, config.imitation_steps, config.imitation_rounds) == (
        "orca-sensor", 1000, 2)
    assert cli.build_config(cli.build_parser().parse_args(["--out", "x"])).imitation_teacher \
        is None
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["--out", "x", "--imitate", "rvo"])


@pytest.mark.parametrize("algo", ["mappo", "wm-mappo"])
def test_the_teacher_reads_only_the_local_columns_of_wider_rows(algo: str, tmp_path: Path,
                                                                encoder_file: Path) -> None:
    extra = ({"encoder_path": str(encoder_file), "env_options": {"map_resolution": 16}}
             if algo == "wm-mappo" else {})
    config = _config(algo=algo, imitation_teacher="orca-sensor", imitation_steps=320,
                     imitation_rounds=2, imitation_epochs=1, **extra)
    train(config, tmp_path / "run", progress_bar=False)
    record = json.loads((tmp_path / "run" / WARM_START_FILE).read_text())
    assert record["samples"] > 0 and all(np.isfinite(record["action_error"]))
