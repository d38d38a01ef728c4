"""PPO training (sb3_ext.training, config, callbacks, cli).

Every variant, resume, bad input, TensorBoard metrics, and one learning test (IPPO beats
random actions by a wide margin).
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import io
import json
import os
import pickle
import shutil
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import mapf_env
from mapf_common.provenance import provenance
from mapf_env.rollout import random_policy, run_episode
from sb3_ext import builder, cli
from sb3_ext import runs as runs_module
from sb3_ext.callbacks import METRICS, MapfMetricsCallback
from sb3_ext.config import PPOConfig
from sb3_ext.loading import load_actor
from sb3_ext.model_files import (
    RECORD_ENTRY,
    TRUST_UNRECORDED_VARIABLE,
    canonical_sha256,
    read_record,
    read_training_state,
)
from sb3_ext.normalizing_ppo import NormalizingPPO
from sb3_ext.runs import CONFIG_FILE, MODEL_FILE, latest_model, model_timesteps, read_run
from sb3_ext.training import train
from sb3_ext.value_norm import BETA
from sb3_ext.vec_env import make_mapf_vec_env
from wm_encoder.config import ModelConfig

N, SCENES = 4, 2
ROLLOUT = 128 * SCENES * N  # agent-steps per PPO update with the default n_steps
SMALL_MAP = 16  # the map size of conftest's encoder_file
TINY = ModelConfig(map_size=SMALL_MAP, channels=(4, 8, 8, 8), hidden_dim=16, latent_dim=8)


def _config(algo: str = "ippo", **changes) -> PPOConfig:
    options = {"n_agents": N, "n_envs": SCENES, "total_steps": 2 * ROLLOUT,
               "checkpoint_every": ROLLOUT, **changes}
    if algo == "wm-mappo":
        options.setdefault("env_options", {"map_resolution": SMALL_MAP})
    return PPOConfig(algo=algo, **options)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, encoder_file: Path) -> dict[str, Path]:
    """One short run of each algorithm: 2 rollouts (2048 agent-steps), a checkpoint each."""
    root = tmp_path_factory.mktemp("runs")
    configs = {"ippo": _config("ippo"), "mappo": _config("mappo"),
               "wm-mappo": _config("wm-mappo", encoder_path=str(encoder_file))}
    return {algo: train(c, root / algo, progress_bar=False) for algo, c in configs.items()}


def _obs_batch(algo: str, encoder_file: Path) -> np.ndarray:
    from wm_encoder.export import load_encoder
    encoder = load_encoder(encoder_file) if algo == "wm-mappo" else None
    options = {"map_resolution": SMALL_MAP} if algo == "wm-mappo" else {}
    venv = make_mapf_vec_env(algo, N, 1, env_options=options, encoder=encoder, seed=123)
    observations = venv.reset()
    venv.close()
    return observations


@pytest.mark.parametrize("algo", ["ippo", "mappo", "wm-mappo"])
def test_each_variant_trains_saves_loads_and_predicts(algo: str, runs: dict[str, Path],
                                                      encoder_file: Path) -> None:
    path = runs[algo]
    assert path == path.parent / MODEL_FILE and model_timesteps(path) == 2 * ROLLOUT
    assert sorted(p.name for p in (path.parent / "checkpoints").iterdir()) == [
        f"ppo_{ROLLOUT}_steps.zip", f"ppo_{2 * ROLLOUT}_steps.zip"]
    run = read_run(path.parent)
    assert run["config"].algo == algo and run["versions"]["stable_baselines3"]
    assert (run["encoder"] is None) == (algo != "wm-mappo")
    if algo == "wm-mappo":  # the precision "auto" resolved to on this machine is recorded
        from wm_encoder.export import resolve_precision
        assert run["encoder"]["precision"] == resolve_precision("auto")
        normalization = run["encoder"]["h_normalization"]  # normalize_h: on by default
        assert len(normalization["shift"]) == TINY.latent_dim and normalization["scale"] > 0
    assert run["layout"]["context_dim"] == (TINY.latent_dim if algo == "wm-mappo" else 0)
    model = PPO.load(path, device="cpu")
    observations = _obs_batch(algo, encoder_file)
    actions, _ = model.predict(observations, deterministic=True)
    assert actions.shape == (N, 2) and np.all(np.abs(actions) <= 1.0)
    again, _ = PPO.load(path, device="cpu").predict(observations, deterministic=True)
    np.testing.assert_array_equal(actions, again)
    if algo == "mappo":  # the actor reads only the local slice
        changed = observations.copy()
        changed[:, 14:] += 1.0
        np.testing.assert_array_equal(model.predict(changed, deterministic=True)[0], actions)


def test_metrics_reach_tensorboard_once_per_scene_episode(runs: dict[str, Path]) -> None:
    (events,) = (runs["ippo"].parent / "tensorboard").glob("PPO_1/events.out.tfevents.*")
    scalars = EventAccumulator(str(events)).Reload()
    tags = set(scalars.Tags()["scalars"])
    assert {f"mapf/{name}" for name in METRICS} <= tags
    # one 128-step rollout = one episode per scene, seen by all 4 agents, counted once
    assert [e.value for e in scalars.Scalars("mapf/episodes")] == [SCENES, SCENES]
    for e in scalars.Scalars("mapf/agent_success"):
        assert 0.0 <= e.value <= 1.0


def test_resume_continues_to_total_steps(tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(_config(total_steps=ROLLOUT), out, progress_bar=False)
    assert model_timesteps(out / MODEL_FILE) == ROLLOUT
    train(_config(total_steps=2 * ROLLOUT), out, progress_bar=False)
    assert model_timesteps(out / MODEL_FILE) == 2 * ROLLOUT
    run = read_run(out)
    assert [{k: r[k] for k in ("from", "num_timesteps")} for r in run["resumes"]] == [
        {"from": MODEL_FILE, "num_timesteps": ROLLOUT}]
    # the code of the first segment and of the resume (mapf_common.provenance)
    assert run["provenance"] == run["resumes"][0]["provenance"] == provenance()
    assert [p.name for p in (out / "tensorboard").iterdir()] == ["PPO_1"]  # same TB run
    # a newer checkpoint than model.zip wins (as after an interrupted run)
    (out / MODEL_FILE).unlink()
    assert latest_model(out) == out / "checkpoints" / f"ppo_{2 * ROLLOUT}_steps.zip"


def test_resumed_wm_mappo_keeps_its_h_normalization(tmp_path: Path, encoder_file: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "wm"
    train(_config("wm-mappo", encoder_path=str(encoder_file), total_steps=ROLLOUT), out,
          progress_bar=False)
    stored = read_run(out)["encoder"]["h_normalization"]

    def refit(*args, **kwargs):
        raise AssertionError("a resumed run refitted its h normalization")

    monkeypatch.setattr(builder, "fit_latent_normalization", refit)
    train(_config("wm-mappo", encoder_path=str(encoder_file), total_steps=2 * ROLLOUT), out,
          progress_bar=False)
    assert read_run(out)["encoder"]["h_normalization"] == stored
    assert model_timesteps(out / MODEL_FILE) == 2 * ROLLOUT


def test_resume_with_value_normalization(tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(_config(total_steps=ROLLOUT, normalize_values=True), out, progress_bar=False)
    assert (out / "vecnormalize.json").is_file()  # plain JSON, no pickle (sb3_ext.model_files)
    stats = json.loads((out / "checkpoints" / f"ppo_vecnormalize_{ROLLOUT}_steps.json")
                       .read_text())
    assert stats["ret_rms"]["count"] > 1 and stats["gamma"] == 0.9
    assert not list(out.rglob("*.pkl"))
    train(_config(total_steps=2 * ROLLOUT, normalize_values=True), out, progress_bar=False)
    assert model_timesteps(out / MODEL_FILE) == 2 * ROLLOUT


class _PickleVecNormalize(BaseCallback):
    """At the end of training, pickles the VecNormalize as SB3's VecNormalize.save does.

    That is the file the old resume read with VecNormalize.load.
    """

    def __init__(self, path: Path) -> None:
        super().__init__()
        self.path = path

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        with open(self.path, "wb") as handle:
            pickle.dump(self.model.get_vec_normalize_env(), handle)


def _sb3_resume(out: Path, config: PPOConfig, vecnormalize: Path | None,
                cls: type[PPO] = PPO) -> PPO:
    """The resume as it was before: SB3's (unpickling) `cls`.load and VecNormalize.load.

    They load our own files; the run is reseeded and continued like sb3_ext.training does.
    """
    steps = model_timesteps(out / MODEL_FILE)
    env = VecMonitor(make_mapf_vec_env(config.algo, config.n_agents, config.n_envs,
                                       seed=config.seed + steps))
    if vecnormalize is not None:
        env = VecNormalize.load(str(vecnormalize), env)
    model = cls.load(out / MODEL_FILE, env=env, device="cpu",
                     tensorboard_log=str(out / "tensorboard"))
    model.set_random_seed(config.seed + steps)
    model.learn(config.total_steps - steps, callback=[MapfMetricsCallback(config.n_agents)],
                tb_log_name="PPO", reset_num_timesteps=False)
    env.close()
    return model


@pytest.mark.parametrize(("algo", "options"), [
    ("ippo", {}), ("mappo", {"normalize_values": True}),
    ("ippo", {"value_norm": True, "advantage_normalization": "agent"})])
def test_resume_trains_bit_identically_to_sb3s_ppo_load(tmp_path: Path, algo: str,
                                                         options: dict) -> None:
    """Resuming rebuilds PPO from the config and loads weights, optimizer state and counters.

    Nothing is unpickled, and the continued run equals SB3's PPO.load resume exactly (with
    ValueNorm: NormalizingPPO.load, and the statistics are among the weights compared).
    """
    normalize_values = options.get("normalize_values", False)
    first = _config(algo, total_steps=ROLLOUT, checkpoint_every=0, **options)
    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    pickled = tmp_path / "vecnormalize.pkl"
    train(first, ours, progress_bar=False,
          callbacks=[_PickleVecNormalize(pickled)] if normalize_values else None)
    shutil.copytree(ours, theirs)
    second = _config(algo, total_steps=2 * ROLLOUT, checkpoint_every=0, **options)
    train(second, ours, progress_bar=False)
    reference = _sb3_resume(theirs, second, pickled if normalize_values else None,
                            NormalizingPPO if options.get("value_norm") else PPO)

    state = read_training_state(ours / MODEL_FILE)
    assert (state.num_timesteps, state.n_updates) == (reference.num_timesteps,
                                                      reference._n_updates)
    assert state.num_timesteps == 2 * ROLLOUT
    expected = reference.policy.state_dict()
    assert set(state.policy) == set(expected)
    for name, tensor in expected.items():
        assert torch.equal(state.policy[name], tensor), name
    optimizer = reference.policy.optimizer.state_dict()
    assert state.optimizer["param_groups"] == optimizer["param_groups"]
    for index, moments in optimizer["state"].items():
        for key, value in moments.items():
            assert torch.equal(state.optimizer["state"][index][key], value), (index, key)
    if second.value_norm:  # restored, not restarted: the statistics have seen both rollouts
        debias = state.policy["value_net.value_norm.debiasing_term"]
        assert float(debias) == pytest.approx(1 - BETA ** (2 * ROLLOUT), rel=1e-12)
        assert reference.advantage_normalization == "agent"
    if normalize_values:
        stats = json.loads((ours / "vecnormalize.json").read_text())["ret_rms"]
        rms = reference.get_vec_normalize_env().ret_rms
        assert (stats["mean"], stats["var"], stats["count"]) == (rms.mean, rms.var, rms.count)


class _MakeDir:
    """Unpickling it calls os.mkdir(path): the marker of code run by a loader."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self) -> tuple:
        return (os.mkdir, (self.path,))


def _rewrite_zip(path: Path, replace: dict[str, bytes], drop: tuple[str, ...] = ()) -> None:
    with zipfile.ZipFile(path) as old:
        entries = {item.filename: old.read(item.filename) for item in old.infolist()}
    with zipfile.ZipFile(path, "w") as new:
        for name, content in entries.items():
            if name not in drop:
                new.writestr(name, replace.get(name, content))


def _poison_data(path: Path, payload: bytes) -> None:
    """Put the payload into the cloudpickled callables of the "data" entry.

    SB3 keeps callables as cloudpickled base64 in "data" (":serialized:"): the payload goes in the
    clip range schedule, the learning-rate schedule and the policy kwargs.
    """
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    encoded = base64.b64encode(payload).decode()
    for key in ("clip_range", "lr_schedule", "observation_space"):
        data[key][":serialized:"] = encoded
    data["policy_kwargs"] = {":type:": "<class 'dict'>", ":serialized:": encoded}
    _rewrite_zip(path, {"data": json.dumps(data).encode()})


def test_resume_never_unpickles_the_run_folder(tmp_path: Path) -> None:
    marker = tmp_path / "payload_ran"
    payload = pickle.dumps(_MakeDir(marker))
    out = tmp_path / "run"
    train(_config(total_steps=ROLLOUT), out, progress_bar=False)
    clean = tmp_path / "clean"
    shutil.copytree(out, clean)
    for model in (out / MODEL_FILE, *(out / "checkpoints").glob("*.zip")):
        _poison_data(model, payload)
    with contextlib.suppress(Exception):  # the payload is live: SB3's loader runs it
        PPO.load(out / MODEL_FILE, device="cpu")
    assert marker.is_dir()
    marker.rmdir()

    # mapf-train run again: resumes from the poisoned zip without running the payload ...
    argv = ["--algo", "ippo", "--agents", str(N), "--n-envs", str(SCENES), "--steps",
            str(2 * ROLLOUT), "--checkpoint-every", str(ROLLOUT), "--no-progress"]
    assert cli.main([*argv, "--out", str(out)]) == 0
    assert not marker.exists()
    assert model_timesteps(out / MODEL_FILE) == 2 * ROLLOUT
    # ... and trains exactly as from the clean folder
    assert cli.main([*argv, "--out", str(clean)]) == 0
    ours, reference = (read_training_state(run / MODEL_FILE) for run in (out, clean))
    assert all(torch.equal(ours.policy[k], v) for k, v in reference.policy.items())

    # a pickle in the weights or the optimizer state is refused, naming the file and entry
    for entry in ("policy.pth", "policy.optimizer.pth"):
        poisoned = tmp_path / f"weights_{entry}"
        shutil.copytree(clean, poisoned)
        buffer = io.BytesIO()
        torch.save({"weights": _MakeDir(marker)}, buffer)
        _rewrite_zip(poisoned / MODEL_FILE, {entry: buffer.getvalue()})
        with pytest.raises(ValueError, match=rf"model\.zip: {entry} is not a plain tensor file"):
            train(_config(total_steps=3 * ROLLOUT), poisoned, progress_bar=False)
        assert not marker.exists()


def test_resume_refuses_a_pickled_vecnormalize_of_an_older_version(tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(_config(total_steps=ROLLOUT, normalize_values=True, checkpoint_every=0), out,
          progress_bar=False)
    (out / "vecnormalize.json").rename(out / "vecnormalize.pkl")  # as an older version left it
    with pytest.raises(ValueError, match=r"vecnormalize\.pkl, a pickle written by an older "
                                         r"version, which is not read"):
        train(_config(total_steps=2 * ROLLOUT, normalize_values=True, checkpoint_every=0), out,
              progress_bar=False)
    (out / "vecnormalize.pkl").write_text("{}")
    (out / "vecnormalize.pkl").rename(out / "vecnormalize.json")
    with pytest.raises(ValueError, match=r"vecnormalize\.json: not a VecNormalize statistics "
                                         r"file \(expected format 'mapf-sb3-vecnormalize'"):
        train(_config(total_steps=2 * ROLLOUT, normalize_values=True, checkpoint_every=0), out,
              progress_bar=False)


def test_load_actor_reads_a_value_norm_run(tmp_path: Path) -> None:
    """The ValueNorm statistics are part of the weights: the actor's policy holds them too."""
    out = tmp_path / "run"
    train(_config(total_steps=ROLLOUT, checkpoint_every=0, value_norm=True), out,
          progress_bar=False)
    loaded = load_actor(out)
    assert loaded.config.value_norm
    head = loaded.actor.policy.value_net
    stored = read_training_state(out / MODEL_FILE).policy
    assert float(stored["value_net.value_norm.debiasing_term"]) > 0  # updated once
    for name, tensor in head.value_norm.state_dict().items():
        assert torch.equal(tensor, stored[f"value_net.value_norm.{name}"]), name
    observations = _obs_batch("ippo", Path())
    reference = PPO.load(out / MODEL_FILE, device="cpu").predict(observations,
                                                                 deterministic=True)[0]
    np.testing.assert_array_equal(loaded.actor.policy.predict(observations,
                                                              deterministic=True)[0], reference)


def _drop_new_options(out: Path, names: tuple[str, ...]) -> None:
    """Make `out` a run of a version before `names` existed: not in config.json, not recorded."""
    data = json.loads((out / CONFIG_FILE).read_text())
    for name in names:
        del data["config"][name]
    (out / CONFIG_FILE).write_text(json.dumps(data))
    for model in (out / MODEL_FILE, *(out / "checkpoints").glob("*.zip")):
        record = read_record(model)
        for name in names:
            del record["training_config"]["config"][name]
        record["config_sha256"] = canonical_sha256(record["training_config"])
        _rewrite_zip(model, {RECORD_ENTRY: json.dumps(record).encode()})


def test_a_run_from_before_value_norm_loads_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(_config(total_steps=ROLLOUT), out, progress_bar=False)
    _drop_new_options(out, ("value_norm", "advantage_normalization"))
    config = read_run(out)["config"]
    assert (config.value_norm, config.advantage_normalization) == (False, "minibatch")
    assert load_actor(out).config == config
    with pytest.raises(ValueError, match=r"changed \['value_norm'\]"):
        train(_config(total_steps=2 * ROLLOUT, value_norm=True), out, progress_bar=False)
    train(_config(total_steps=2 * ROLLOUT), out, progress_bar=False)
    assert model_timesteps(out / MODEL_FILE) == 2 * ROLLOUT


def test_a_wm_local_run_from_before_the_projections_loads_resumes_and_evaluates(
        tmp_path: Path, encoder_file: Path) -> None:
    out = tmp_path / "run"
    options = {"map_resolution": SMALL_MAP, "max_cycles": 16}
    config = _config("wm-local", encoder_path=str(encoder_file), env_options=options,
                     n_envs=1, n_steps=16, total_steps=16 * N, checkpoint_every=0)
    train(config, out, progress_bar=False)
    actions_before = _wm_local_actions(out)
    _drop_new_options(out, ("f_projection", "h_projection"))
    assert "f_projection" not in json.loads((out / CONFIG_FILE).read_text())["config"]
    stored = read_run(out)["config"]
    assert (stored.f_projection, stored.h_projection) == (None, None)
    np.testing.assert_array_equal(_wm_local_actions(out), actions_before)  # evaluates
    with pytest.raises(ValueError, match=r"changed \['f_projection'\]"):
        train(dataclasses.replace(config, total_steps=32 * N, f_projection=2), out,
              progress_bar=False)
    train(dataclasses.replace(config, total_steps=32 * N), out, progress_bar=False)
    assert model_timesteps(out / MODEL_FILE) == 32 * N


def _wm_local_actions(run: Path) -> np.ndarray:
    """The deterministic actions of `run`'s loaded actor on one fixed 4-robot scene."""
    env = mapf_env.parallel_env(n_agents=N, map_resolution=SMALL_MAP, observe_position=True)
    observations, _ = env.reset(seed=9)
    local = np.stack([observations[a] for a in env.possible_agents])
    return load_actor(run).actor(local, env.state())


def test_every_model_records_its_training_config(runs: dict[str, Path]) -> None:
    for algo, path in runs.items():
        run = read_run(path.parent)
        for model in (path, *(path.parent / "checkpoints").glob("*.zip")):
            record = read_record(model)
            assert record["training_config"] == runs_module.training_snapshot(run), algo
            assert len(record["config_sha256"]) == 64
        snapshot = record["training_config"]
        assert "total_steps" not in snapshot["config"] and snapshot["config"]["algo"] == algo
        assert (snapshot["encoder"] is None) == (algo != "wm-mappo")


@pytest.mark.parametrize(("block", "key", "value"), [
    ("config", "learning_rate", 1e-3),
    ("config", "env_options", {"max_cycles": 64}),
    ("layout", "obs_dim", 13),
])
def test_resume_refuses_a_config_json_edited_after_training(tmp_path: Path, block: str,
                                                            key: str, value) -> None:
    out = tmp_path / "run"
    train(_config(total_steps=ROLLOUT, checkpoint_every=0), out, progress_bar=False)
    data = json.loads((out / CONFIG_FILE).read_text())
    data[block][key] = value
    (out / CONFIG_FILE).write_text(json.dumps(data))
    edited = {k: v for k, v in data["config"].items() if k != "total_steps"}
    with pytest.raises(ValueError, match=rf"config\.json was changed after training .*"
                                         rf"{block}\.{key}: trained with"):
        train(PPOConfig(**edited, total_steps=2 * ROLLOUT), out, progress_bar=False)
    assert model_timesteps(out / MODEL_FILE) == ROLLOUT


def test_a_model_of_an_older_version_resumes_with_a_warning_if_trusted(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "run"
    train(_config(total_steps=ROLLOUT, checkpoint_every=0), out, progress_bar=False)
    _rewrite_zip(out / MODEL_FILE, {}, drop=(RECORD_ENTRY,))  # as written before records
    monkeypatch.delenv(TRUST_UNRECORDED_VARIABLE, raising=False)
    with pytest.raises(ValueError, match="records no training config"):
        train(_config(total_steps=2 * ROLLOUT, checkpoint_every=0), out, progress_bar=False)
    monkeypatch.setenv(TRUST_UNRECORDED_VARIABLE, "1")
    with pytest.warns(UserWarning, match="records no training config"):
        train(_config(total_steps=2 * ROLLOUT, checkpoint_every=0), out, progress_bar=False)
    assert read_record(out / MODEL_FILE) is not None  # the new model.zip has one


@pytest.mark.parametrize(("changes", "message"), [
    ({"algo": "sac"}, r"algo must be one of \['ippo', 'mappo', 'wm-mappo', 'wm-local'\]"),
    ({"algo": "wm-mappo"}, "needs encoder_path"),
    ({"n_minibatches": 3}, "n_minibatches=3"),
    ({"gamma": 1.5}, "gamma"),
    ({"learning_rate": 0.0}, "learning_rate"),
    ({"n_agents": 0}, "n_agents"),
    ({"env_options": {"lidar_rnage": 0.1}}, "lidar_rnage"),
    ({"env_options": {"n_agents": 3}}, "n_agents"),
    ({"clip_range_vf": float("nan")}, "clip_range_vf"),
    ({"encoder_path": 3}, "encoder_path"),
    ({"encoder_precision": "float16"}, r"encoder_precision must be one of \['auto'"),
    ({"advantage_normalization": "rollout"},
     r"advantage_normalization must be one of \['minibatch', 'batch', 'agent', 'none'\], "
     r"got 'rollout'"),
    ({"advantage_normalization": "agent", "n_steps": 1}, r"needs n_steps >= 2, got n_steps=1"),
    ({"value_norm": True, "normalize_values": True},
     "value_norm and normalize_values exclude each other"),
    ({"value_norm": 1}, "value_norm must be a bool"),
])
def test_bad_config_is_refused(changes: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PPOConfig(**changes)


def test_config_round_trips_and_cites_its_sources() -> None:
    config = _config("mappo", clip_range_vf=None)
    assert PPOConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    defaults = PPOConfig()
    assert (defaults.clip_range, defaults.gamma, defaults.gae_lambda, defaults.ent_coef,
            defaults.n_epochs, defaults.n_minibatches) == (0.2, 0.9, 0.9, 1e-4, 5, 2)
    assert defaults.batch_size == 128 * 8 * 20 // 2
    assert all(entry["source"] for entry in PPOConfig().describe().values())
    with pytest.raises(ValueError, match="unknown PPOConfig keys"):
        PPOConfig.from_dict({"algo": "ippo", "lr": 1.0})


def test_bad_runs_fail_before_training(tmp_path: Path, encoder_file: Path,
                                       runs: dict[str, Path]) -> None:
    wrong_size = _config("wm-mappo", encoder_path=str(encoder_file), env_options={})
    with pytest.raises(ValueError, match=r"map_size=16 .* map_resolution=64"):
        train(wrong_size, tmp_path / "a", progress_bar=False)
    missing = _config("wm-mappo", encoder_path=str(tmp_path / "none.pt"))
    with pytest.raises(ValueError, match=r"none\.pt"):
        train(missing, tmp_path / "b", progress_bar=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()

    ippo_dir = runs["ippo"].parent
    before = (ippo_dir / MODEL_FILE).stat().st_mtime_ns, (ippo_dir / CONFIG_FILE).read_bytes()
    with pytest.raises(ValueError, match="algo='ippo'"):
        train(_config("mappo", total_steps=4 * ROLLOUT), ippo_dir, progress_bar=False)
    with pytest.raises(ValueError, match=r"changed \['gamma'\]"):
        train(_config(gamma=0.99, total_steps=4 * ROLLOUT), ippo_dir, progress_bar=False)
    for option in ({"value_norm": True}, {"advantage_normalization": "batch"}):
        with pytest.raises(ValueError, match=rf"changed \[{next(iter(option))!r}\]"):
            train(_config(**option, total_steps=4 * ROLLOUT), ippo_dir, progress_bar=False)
    with pytest.raises(ValueError, match="resume=True"):
        train(_config(total_steps=4 * ROLLOUT), ippo_dir, progress_bar=False, resume=False)
    after = (ippo_dir / MODEL_FILE).stat().st_mtime_ns, (ippo_dir / CONFIG_FILE).read_bytes()
    assert after == before


def test_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["--algo", "sac"], ["--algo", "wm-mappo"], ["--agents", "0"]):
        with pytest.raises(SystemExit) as exit_info:
            cli.main([*argv, "--out", str(tmp_path / "x")])
        assert exit_info.value.code == 2
    assert not (tmp_path / "x").exists()
    argv = ["--algo", "ippo", "--agents", str(N), "--steps", str(ROLLOUT // 2), "--n-envs", "1",
            "--out", str(tmp_path / "run"), "--no-progress", "--checkpoint-every", "0"]
    assert cli.main(argv) == 0
    assert "model saved to" in capsys.readouterr().out
    assert model_timesteps(tmp_path / "run" / MODEL_FILE) == ROLLOUT // 2
    assert cli.main([*argv[:-3], "--no-resume", "--no-progress"]) == 2  # the run exists


def _agent_success(env, policy, seeds: range) -> float:
    return float(np.mean([run_episode(env, policy, seed)["agent_success"] for seed in seeds]))


def test_ippo_learns_to_reach_goals(tmp_path: Path) -> None:
    """IPPO on 4 agents, 51k agent-steps (~10 s here): far above random actions.

    On 8 held-out seeds, deterministic actions. Measured: 1.000 vs 0.031 for training seeds 0-3.
    """
    config = PPOConfig(algo="ippo", n_agents=4, n_envs=4, total_steps=50_000,
                       learning_rate=1e-3, seed=0, checkpoint_every=0)
    start = time.perf_counter()
    model = PPO.load(train(config, tmp_path / "ippo", progress_bar=False), device="cpu")
    seconds = time.perf_counter() - start
    env = mapf_env.parallel_env(n_agents=4)
    seeds = range(10_000, 10_008)  # training scenes use seeds 0..3 and their own streams
    trained = _agent_success(env, lambda obs: model.predict(obs, deterministic=True)[0], seeds)
    rng = np.random.default_rng(0)
    random = _agent_success(env, random_policy(rng), seeds)
    print(f"IPPO 4 agents, {model.num_timesteps} agent-steps in {seconds:.1f} s: agent "
          f"success trained {trained:.3f} vs random {random:.3f}")
    assert trained >= random + 0.5 and trained >= 0.75


def test_recommended_preset_learns_at_8_agents(tmp_path: Path) -> None:
    """IPPO, recommended preset, 8 robots from scratch: far above random actions.

    Its own defaults (learning rate 3e-4, Table 5.1), 8 held-out seeds, deterministic actions.
    """
    from sb3_ext.config import preset_config

    config = preset_config("recommended", algo="ippo", n_agents=8, n_envs=2,
                           total_steps=RECOMMENDED_STEPS, seed=0, checkpoint_every=0)
    start = time.perf_counter()
    model = PPO.load(train(config, tmp_path / "ippo", progress_bar=False), device="cpu")
    seconds = time.perf_counter() - start
    env = mapf_env.parallel_env(n_agents=8, **config.env_options)
    seeds = range(10_000, 10_008)
    trained = _agent_success(env, lambda obs: model.predict(obs, deterministic=True)[0], seeds)
    random = _agent_success(env, random_policy(np.random.default_rng(0)), seeds)
    print(f"IPPO 8 agents, recommended, {model.num_timesteps} agent-steps in {seconds:.1f} s: "
          f"agent success trained {trained:.3f} vs random {random:.3f}")
    assert trained >= random + 0.5 and trained >= 0.75


RECOMMENDED_STEPS = 150_000
