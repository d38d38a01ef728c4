"""load_actor (sb3_ext.loading): a trained actor from its run folder, never unpickling."""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import io
import json
import os
import pickle
import shutil
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

import mapf_env
from sb3_ext.builder import run_map_to_latent
from sb3_ext.config import PPOConfig
from sb3_ext.evaluate import ActorPolicy
from sb3_ext.loading import LoadedActor, load_actor, run_dir_of
from sb3_ext.model_files import RECORD_ENTRY, TRUST_UNRECORDED_VARIABLE
from sb3_ext.runs import CONFIG_FILE, MODEL_FILE, read_run
from sb3_ext.training import train
from wm_encoder.config import ModelConfig
from wm_encoder.export import export_encoder, load_encoder

N = 3
SMALL_MAP = 16  # the map size of conftest's encoder_file
TINY = ModelConfig(map_size=SMALL_MAP, channels=(4, 8, 8, 8), hidden_dim=16, latent_dim=8)
ROLLOUT = 16 * N  # n_steps=16, one scene: one PPO update


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread() -> Iterator[None]:
    """Run the tests here on one torch thread.

    The networks here are tiny: one thread is fastest, and OpenMP's spinning threads cost
    a lot when the machine's cores are busy with other work.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


WORLD_MODEL = ("wm-mappo", "wm-local")


def _options(layout: str) -> dict:
    return {"max_cycles": 16, **({"map_resolution": SMALL_MAP} if layout in WORLD_MODEL else {}),
            **({"observe_position": True} if layout == "wm-local" else {})}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, encoder_file: Path) -> dict[str, Path]:
    """One run folder per layout: one 48-agent-step PPO update, a checkpoint at 48 steps."""
    root = tmp_path_factory.mktemp("runs")
    out = {}
    for layout in ("ippo", "mappo", *WORLD_MODEL):
        config = PPOConfig(algo=layout, n_agents=N, n_envs=1, n_steps=16, total_steps=ROLLOUT,
                           checkpoint_every=ROLLOUT, env_options=_options(layout),
                           encoder_path=str(encoder_file) if layout in WORLD_MODEL else None)
        out[layout] = train(config, root / layout, progress_bar=False).parent
    return out


def _scene(layout: str, n_agents: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    env = mapf_env.parallel_env(n_agents=n_agents, **_options(layout))
    observations, _ = env.reset(seed=seed)
    return np.stack([observations[a] for a in env.possible_agents]), env.state()


def _reference(zip_path: Path, layout: str, encoder_file: Path) -> ActorPolicy:
    """The actor of the same zip through SB3's own (unpickling) PPO.load.

    It uses the map → h training built (`sb3_ext.builder.run_map_to_latent`: precision and h
    normalization).
    """
    map_to_h = None
    if layout in WORLD_MODEL:
        run = read_run(run_dir_of(zip_path))
        encoder = load_encoder(encoder_file).with_precision(run["encoder"]["precision"])
        map_to_h = run_map_to_latent(run["config"], encoder, run["encoder"])
        assert map_to_h.normalization is not None  # normalize_h is on by default
        assert (map_to_h.spatial_normalization is not None) == (layout == "wm-local")
    return ActorPolicy(PPO.load(zip_path, device="cpu"), layout, map_to_h)


@pytest.mark.parametrize("layout", ["ippo", "mappo", *WORLD_MODEL])
def test_loaded_actor_acts_like_ppo_load(layout: str, runs: dict[str, Path],
                                         encoder_file: Path) -> None:
    run_dir = runs[layout]
    checkpoint = run_dir / "checkpoints" / f"ppo_{ROLLOUT}_steps.zip"
    for given, zip_path in ((run_dir, run_dir / MODEL_FILE),
                            (run_dir / MODEL_FILE, run_dir / MODEL_FILE),
                            (checkpoint, checkpoint)):
        loaded = load_actor(given)
        assert isinstance(loaded, LoadedActor) and loaded.algo == layout
        assert loaded.model_path == zip_path and loaded.run_dir == run_dir
        assert loaded.config == read_run(run_dir)["config"]
        assert loaded.encoder_path == (encoder_file if layout in WORLD_MODEL else None)
        assert not loaded.actor.policy.training
        reference = _reference(zip_path, layout, encoder_file)
        for n_agents, seed in ((N, 5), (7, 6)):  # the training N and another one
            observations, state_map = _scene(layout, n_agents, seed)
            state_map = state_map if layout in WORLD_MODEL else None
            actions = loaded.actor(observations, state_map)
            assert actions.shape == (n_agents, 2)
            np.testing.assert_array_equal(actions, reference(observations, state_map))
    with pytest.raises(dataclasses.FrozenInstanceError):
        loaded.algo = "ippo"  # type: ignore[misc]


def test_wm_mappo_actor_holds_the_checked_encoder(runs: dict[str, Path],
                                                  encoder_file: Path) -> None:
    loaded = load_actor(runs["wm-mappo"], encoder_path=encoder_file)
    extractor = loaded.actor.policy.pi_features_extractor
    assert loaded.actor.map_to_h is extractor.map_to_h  # via extractor_kwargs
    assert (loaded.actor.map_to_h.map_size, loaded.actor.map_to_h.latent_dim) == (SMALL_MAP, 8)
    assert not any(p.requires_grad for p in loaded.actor.map_to_h.encoder.parameters())
    stored = json.loads((runs["wm-mappo"] / CONFIG_FILE).read_text())["encoder"]["precision"]
    assert loaded.actor.map_to_h.precision == stored  # the precision training used


def test_the_stored_encoder_precision_is_used(tmp_path: Path, runs: dict[str, Path],
                                              encoder_file: Path) -> None:
    copy = _copy_run(runs["wm-mappo"], tmp_path / "run",
                     (runs["wm-mappo"] / MODEL_FILE).read_bytes())
    data = json.loads((copy / CONFIG_FILE).read_text())
    for precision in ("float32", "bfloat16"):
        data["encoder"]["precision"] = precision
        (copy / CONFIG_FILE).write_text(json.dumps(data))
        loaded = load_actor(copy, encoder_path=encoder_file)
        assert loaded.actor.map_to_h.precision == precision


class _MakeDir:
    """Unpickling it calls os.mkdir(path): the marker of code run by a loader."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self) -> tuple:
        return (os.mkdir, (self.path,))


def _rewrite_zip(source: Path, target: Path, replace: dict[str, bytes],
                 drop: tuple[str, ...] = ()) -> Path:
    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, "w") as new:
        for item in old.infolist():
            if item.filename not in drop:
                new.writestr(item.filename, replace.get(item.filename,
                                                        old.read(item.filename)))
    return target


def _copy_run(run_dir: Path, target: Path, model: bytes | None = None) -> Path:
    target.mkdir()
    shutil.copy(run_dir / CONFIG_FILE, target / CONFIG_FILE)
    if model is not None:
        (target / MODEL_FILE).write_bytes(model)
    return target


def test_a_malicious_model_zip_is_never_unpickled(tmp_path: Path, runs: dict[str, Path]) -> None:
    marker = tmp_path / "payload_ran"
    payload = pickle.dumps(_MakeDir(marker))
    model = runs["ippo"] / MODEL_FILE
    with zipfile.ZipFile(model) as archive:
        data = json.loads(archive.read("data"))
    data["policy_kwargs"][":serialized:"] = base64.b64encode(payload).decode()
    evil = _copy_run(runs["ippo"], tmp_path / "evil")
    _rewrite_zip(model, evil / MODEL_FILE, {"data": json.dumps(data).encode()})

    with contextlib.suppress(Exception):  # the payload is live: SB3's loader runs it
        PPO.load(evil / MODEL_FILE, device="cpu")
    assert marker.is_dir()
    marker.rmdir()

    observations, _ = _scene("ippo", 4, seed=1)
    expected = load_actor(model).actor(observations)
    np.testing.assert_array_equal(load_actor(evil).actor(observations), expected)
    _rewrite_zip(model, evil / MODEL_FILE, {"data": payload})  # "data" as a raw pickle
    np.testing.assert_array_equal(load_actor(evil).actor(observations), expected)
    buffer = io.BytesIO()
    torch.save({"weights": _MakeDir(marker)}, buffer)  # a pickle in the weights themselves
    _rewrite_zip(model, evil / MODEL_FILE, {"policy.pth": buffer.getvalue()})
    with pytest.raises(ValueError, match=r"policy\.pth is not a plain tensor file"):
        load_actor(evil)
    assert not marker.exists()


def test_checkpoints_belong_to_the_folder_above(runs: dict[str, Path]) -> None:
    run_dir = runs["ippo"]
    assert run_dir_of(run_dir / "checkpoints" / "ppo_48_steps.zip") == run_dir
    assert run_dir_of(run_dir / MODEL_FILE) == run_dir


def test_errors_name_the_path(tmp_path: Path, runs: dict[str, Path], encoder_file: Path,
                              monkeypatch: pytest.MonkeyPatch) -> None:
    ippo = runs["ippo"]
    with pytest.raises(ValueError, match=r"nowhere.*no such run folder or model zip"):
        load_actor(tmp_path / "nowhere")
    lonely = tmp_path / "lonely"
    lonely.mkdir()
    shutil.copy(ippo / MODEL_FILE, lonely / MODEL_FILE)
    with pytest.raises(ValueError, match=r"lonely.*config\.json"):
        load_actor(lonely)
    with pytest.raises(ValueError, match=r"lonely.*config\.json"):
        load_actor(lonely / MODEL_FILE)
    with pytest.raises(ValueError, match=r"no_model.*holds no model\.zip"):
        load_actor(_copy_run(ippo, tmp_path / "no_model"))
    with pytest.raises(ValueError, match=r"not_zip.*not an SB3 model zip"):
        load_actor(_copy_run(ippo, tmp_path / "not_zip", model=b"not a zip"))
    empty = io.BytesIO()
    with zipfile.ZipFile(empty, "w") as archive:
        archive.writestr("data", "{}")
    with pytest.raises(ValueError, match=r"no_weights.*records no training config"):
        load_actor(_copy_run(ippo, tmp_path / "no_weights", model=empty.getvalue()))
    mappo_weights = (runs["mappo"] / MODEL_FILE).read_bytes()
    swapped = _copy_run(ippo, tmp_path / "swapped", model=mappo_weights)
    with pytest.raises(ValueError, match=r"swapped.config\.json was changed after training "
                                         r"\(or model\.zip comes from another run\).*"
                                         r"config\.algo: trained with 'mappo'"):
        load_actor(swapped)
    _rewrite_zip(runs["mappo"] / MODEL_FILE, swapped / MODEL_FILE, {}, drop=(RECORD_ENTRY,))
    monkeypatch.setenv(TRUST_UNRECORDED_VARIABLE, "1")
    with pytest.warns(UserWarning, match="records no training config"), pytest.raises(
            ValueError, match=r"swapped.*do not fit.*mismatched \['mlp_extractor"):
        load_actor(swapped)  # a zip of an older version: the weights' shapes still checked
    with pytest.raises(ValueError, match="device"):
        load_actor(ippo, device="abacus")


def test_the_encoder_must_be_the_one_trained_with(tmp_path: Path, runs: dict[str, Path],
                                                  encoder_file: Path) -> None:
    other = export_encoder(encoder_file.parent / "checkpoint.pt", tmp_path / "other.pt",
                           data_summary={"another": "summary"})  # same weights, other bytes
    assert load_encoder(other).latent_dim == TINY.latent_dim
    with pytest.raises(ValueError, match=r"other\.pt is not the one this run was trained with"):
        load_actor(runs["wm-mappo"], encoder_path=other)
    with pytest.raises(ValueError, match=r"missing\.pt of run .* not found; pass encoder_path"):
        load_actor(runs["wm-mappo"], encoder_path=tmp_path / "missing.pt")
    moved = _copy_run(runs["wm-mappo"], tmp_path / "moved",
                      model=(runs["wm-mappo"] / MODEL_FILE).read_bytes())
    config = json.loads((moved / CONFIG_FILE).read_text())
    config["encoder"]["path"] = str(tmp_path / "gone.pt")
    (moved / CONFIG_FILE).write_text(json.dumps(config))
    with pytest.raises(ValueError, match=r"gone\.pt"):
        load_actor(moved)
    assert load_actor(moved, encoder_path=encoder_file).encoder_path == encoder_file


def _edit_config(run_dir: Path, target: Path, edit) -> Path:
    """A copy of `run_dir` (config.json, model.zip, checkpoints) with its config.json edited.

    `edit` changes the copy's config.json, after training.
    """
    shutil.copytree(run_dir, target)
    data = json.loads((target / CONFIG_FILE).read_text())
    edit(data)
    (target / CONFIG_FILE).write_text(json.dumps(data))
    return target


def _set_algo(data: dict) -> None:  # the edit keeps config.json self-consistent
    data["config"]["algo"] = data["layout"]["algo"] = "ippo"


@pytest.mark.parametrize(("layout", "edit", "changed"), [
    ("mappo", _set_algo, "config.algo: trained with 'mappo', config.json has 'ippo'"),
    ("ippo", lambda d: d["config"]["env_options"].update(max_cycles=64),
     "config.env_options: trained with {'max_cycles': 16}, config.json has {'max_cycles': 64}"),
    ("ippo", lambda d: d["config"].update(gamma=0.99), "config.gamma: trained with 0.9"),
    ("wm-mappo", lambda d: d["encoder"]["h_normalization"].update(scale=0.125),
     "encoder.h_normalization: trained with"),
    ("wm-local", lambda d: d["encoder"]["spatial_normalization"].update(scale=0.125),
     "encoder.spatial_normalization: trained with"),
])
def test_a_config_json_edited_after_training_is_refused(tmp_path: Path, runs: dict[str, Path],
                                                       layout: str, edit, changed: str) -> None:
    edited = _edit_config(runs[layout], tmp_path / "edited", edit)
    for given in (edited, edited / "checkpoints" / f"ppo_{ROLLOUT}_steps.zip"):
        with pytest.raises(ValueError) as error:
            load_actor(given)
        message = str(error.value)
        assert message.startswith(f"{edited / CONFIG_FILE} was changed after training")
        assert changed in message and str(given if given.is_file() else edited / MODEL_FILE) \
            in message


def test_an_untouched_or_harmlessly_edited_run_loads(tmp_path: Path, runs: dict[str, Path],
                                                    encoder_file: Path) -> None:
    def harmless(data: dict) -> None:  # what may change without changing the weights' meaning
        data["config"].update(total_steps=10**6, checkpoint_every=0, device="cuda")
        data["versions"] = {}

    observations, _ = _scene("ippo", N, seed=2)
    expected = load_actor(runs["ippo"]).actor(observations)
    edited = _edit_config(runs["ippo"], tmp_path / "harmless", harmless)
    np.testing.assert_array_equal(load_actor(edited).actor(observations), expected)
    wm = _edit_config(runs["wm-mappo"], tmp_path / "wm",
                      lambda d: d["config"].update(encoder_path="/moved/encoder.pt"))
    assert load_actor(wm, encoder_path=encoder_file).algo == "wm-mappo"


def test_a_zip_without_its_record_is_refused_even_with_an_edited_config(
        tmp_path: Path, runs: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    """Deleting mapf_run.json must not turn the edited-config check off (issue 22, item 8)."""
    relabelled = _copy_run(runs["ippo"], tmp_path / "relabelled")
    _rewrite_zip(runs["ippo"] / MODEL_FILE, relabelled / MODEL_FILE, {}, drop=(RECORD_ENTRY,))
    data = json.loads((relabelled / CONFIG_FILE).read_text())
    data["config"]["algo"] = "mappo"
    (relabelled / CONFIG_FILE).write_text(json.dumps(data))
    monkeypatch.delenv(TRUST_UNRECORDED_VARIABLE, raising=False)
    with pytest.raises(ValueError, match=rf"relabelled.model\.zip records no training config "
                                         rf"\(no mapf_run\.json.*refusing it \(if you trust "
                                         rf"this run folder, set {TRUST_UNRECORDED_VARIABLE}=1"):
        load_actor(relabelled)
    from mapf_experiment.cli import eval_main

    assert eval_main([str(relabelled), "--agents", "2", "--episodes", "1", "--out",
                      str(tmp_path / "eval")]) == 2
    assert not (tmp_path / "eval").exists()


def test_a_model_of_an_older_version_loads_with_a_warning_if_trusted(
        tmp_path: Path, runs: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    old = _copy_run(runs["ippo"], tmp_path / "old")
    _rewrite_zip(runs["ippo"] / MODEL_FILE, old / MODEL_FILE, {}, drop=(RECORD_ENTRY,))
    with pytest.raises(ValueError, match="records no training config"):
        load_actor(old)
    monkeypatch.setenv(TRUST_UNRECORDED_VARIABLE, "1")
    with pytest.warns(UserWarning, match=r"model\.zip records no training config .* cannot "
                                         r"check that .*config\.json was not edited"):
        loaded = load_actor(old)
    observations, _ = _scene("ippo", N, seed=3)
    np.testing.assert_array_equal(loaded.actor(observations),
                                  load_actor(runs["ippo"]).actor(observations))
