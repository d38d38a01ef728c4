"""Collection: arrays as specified, equal to a replay of the env, deterministic, resumable."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

import mapf_env
import wm_encoder.collect as collect_module
from wm_encoder.collect import (
    collect,
    collect_preset,
    episode_randomness,
    occupancy_grid,
    plan_shards,
)
from wm_encoder.config import COLLECT_PRESETS, CollectConfig
from wm_encoder.shards import FIELDS, file_sha256, read_manifest, read_shard

TINY = CollectConfig(agent_counts=(2, 5), episodes_per_count=3, steps_per_episode=8,
                     episodes_per_shard=2)


def _arrays(root: Path) -> list[dict[str, np.ndarray]]:
    return [read_shard(root / s["file"]) for s in read_manifest(root)["shards"]]


def _assert_same(a: list[dict[str, np.ndarray]], b: list[dict[str, np.ndarray]]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for name in x:
            np.testing.assert_array_equal(x[name], y[name], err_msg=name)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("reference")
    collect(TINY, root, progress=False)
    return root


def test_manifest_and_shapes(reference: Path) -> None:
    manifest = read_manifest(reference)
    assert manifest["complete"] and manifest["map_size"] == 64
    assert manifest["config"] == TINY.to_dict()
    assert [s["file"] for s in manifest["shards"]] == [s["file"] for s in plan_shards(TINY)]
    assert [s["episode_ids"] for s in manifest["shards"]] == [[0, 1], [2], [3, 4], [5]]
    for entry in manifest["shards"]:
        path = reference / entry["file"]
        assert entry["bytes"] == path.stat().st_size and entry["sha256"] == file_sha256(path)
        arrays = read_shard(path)
        frames = entry["n_frames"]
        assert frames == 8 * len(entry["episode_ids"]) == sum(entry["episode_frames"])
        assert {k: v.dtype for k, v in arrays.items()} == FIELDS
        assert arrays["maps"].shape == (frames, 64, 64, 3)
        assert arrays["occupancy"].shape == (frames, 8, 8)
        for name in ("episode_id", "step", "n_agents", "mean_goal_distance"):
            assert arrays[name].shape == (frames,)
        assert (arrays["n_agents"] == entry["n_agents"]).all()
        assert (arrays["occupancy"].sum(axis=(1, 2)) == entry["n_agents"]).all()
        np.testing.assert_array_equal(arrays["episode_id"],
                                      np.repeat(entry["episode_ids"], 8))
        np.testing.assert_array_equal(arrays["step"], np.tile(np.arange(1, 9),
                                                              len(entry["episode_ids"])))
        with np.load(path, allow_pickle=False) as npz:  # plain np.load reads it too
            np.testing.assert_array_equal(npz["maps"], arrays["maps"])


def test_maps_and_ground_truth_equal_a_replay(reference: Path) -> None:
    for shard in plan_shards(TINY):
        arrays = read_shard(reference / shard["file"])
        env = mapf_env.parallel_env(n_agents=shard["n_agents"], max_cycles=8)
        row = 0
        for episode in shard["episodes"]:
            seed, actions = episode_randomness(TINY, shard["n_agents"], episode)
            assert actions.shape == (8, shard["n_agents"], 2)
            assert np.abs(actions).max() <= 1.0
            env.reset(seed=seed)
            for t in range(8):
                env.step(dict(zip(env.possible_agents, actions[t], strict=True)))
                np.testing.assert_array_equal(arrays["maps"][row], env.state())
                np.testing.assert_array_equal(arrays["occupancy"][row],
                                              occupancy_grid(env.positions, 1.0, 8))
                distance = np.linalg.norm(env.goals - env.positions, axis=1).mean()
                assert arrays["mean_goal_distance"][row] == pytest.approx(distance, rel=1e-6)
                row += 1


def test_episodes_differ() -> None:
    seed_a, actions_a = episode_randomness(TINY, 2, 0)
    seed_b, actions_b = episode_randomness(TINY, 2, 1)
    seed_c, _ = episode_randomness(TINY, 5, 0)
    assert len({seed_a, seed_b, seed_c}) == 3 and not np.array_equal(actions_a, actions_b)


def test_occupancy_grid_convention() -> None:
    positions = np.array([[-0.99, 0.99], [0.99, -0.99], [0.99, -0.99], [0.1, 0.1], [5.0, 0.0]])
    grid = occupancy_grid(positions, 1.0, 4)
    assert grid.dtype == np.uint16 and grid.sum() == 5
    assert grid[0, 0] == 1  # top left: x low, y high
    assert grid[3, 3] == 2  # bottom right
    assert grid[1, 2] == 1  # just above and right of the centre
    assert grid[2, 3] == 1  # outside the square: clipped into the border cell


def test_deterministic(reference: Path, tmp_path: Path) -> None:
    collect(TINY, tmp_path, progress=False)
    _assert_same(_arrays(tmp_path), _arrays(reference))
    assert read_manifest(tmp_path) == read_manifest(reference)  # same bytes, same sha256


def test_resume_after_interruption(reference: Path, tmp_path: Path,
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    real_write = collect_module.write_shard
    calls = []

    def failing_write(path, arrays, *args, **kwargs):
        if calls:
            raise KeyboardInterrupt("simulated interruption")
        calls.append(path)
        real_write(path, arrays, *args, **kwargs)

    monkeypatch.setattr(collect_module, "write_shard", failing_write)
    with pytest.raises(KeyboardInterrupt):
        collect(TINY, tmp_path, progress=False)
    manifest = read_manifest(tmp_path)
    assert not manifest["complete"] and len(manifest["shards"]) == 1
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted([manifest["shards"][0]["file"], "manifest.json"])  # no temp left
    first = tmp_path / manifest["shards"][0]["file"]
    before = first.stat()
    (tmp_path / ".shard-00001-n002.npz.x1y2.tmp").write_bytes(b"half a shard")  # a killed write
    monkeypatch.setattr(collect_module, "write_shard", real_write)
    collect(TINY, tmp_path, progress=False)
    after = first.stat()
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)
    _assert_same(_arrays(tmp_path), _arrays(reference))
    assert read_manifest(tmp_path) == read_manifest(reference)
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*"))


def test_resume_recollects_missing_and_unlisted_shards(reference: Path, tmp_path: Path) -> None:
    collect(TINY, tmp_path, progress=False)
    manifest = read_manifest(tmp_path)
    stats = {s["file"]: (tmp_path / s["file"]).stat() for s in manifest["shards"]}
    # the last shard dropped from the manifest, the second deleted from disk
    (tmp_path / manifest["shards"][1]["file"]).unlink()
    dropped = manifest["shards"].pop()
    manifest["complete"] = False
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    collect(TINY, tmp_path, progress=False)
    _assert_same(_arrays(tmp_path), _arrays(reference))
    for name in (manifest["shards"][0]["file"], manifest["shards"][2]["file"]):
        stat = (tmp_path / name).stat()
        assert (stat.st_ino, stat.st_mtime_ns) == (stats[name].st_ino, stats[name].st_mtime_ns)
    assert (tmp_path / dropped["file"]).stat().st_ino != stats[dropped["file"]].st_ino


def test_resume_recollects_a_corrupted_shard_of_the_same_size(reference: Path,
                                                              tmp_path: Path) -> None:
    collect(TINY, tmp_path, progress=False)
    manifest = read_manifest(tmp_path)
    bad = tmp_path / manifest["shards"][2]["file"]
    good = tmp_path / manifest["shards"][0]["file"]
    good_stat = good.stat()
    data = bytearray(bad.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size: the old size check passed it as complete
    bad.write_bytes(bytes(data))
    messages: list[str] = []
    resumed = collect(TINY, tmp_path, progress=False, log=messages.append)
    assert len(messages) == 1
    assert messages[0].startswith(f"shard {bad} listed in manifest.json: checksum mismatch")
    assert messages[0].endswith("; collecting it again")
    assert resumed["complete"] and resumed == read_manifest(reference)
    assert file_sha256(bad) == resumed["shards"][2]["sha256"]
    _assert_same(_arrays(tmp_path), _arrays(reference))
    assert (good.stat().st_ino, good.stat().st_mtime_ns) == (good_stat.st_ino,
                                                             good_stat.st_mtime_ns)


def test_complete_collection_is_left_alone(tmp_path: Path) -> None:
    collect(TINY, tmp_path, progress=False)
    stats = {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.npz")}
    manifest = collect(TINY, tmp_path, progress=False)
    assert manifest == read_manifest(tmp_path) and manifest["complete"]
    assert stats == {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.npz")}


def test_different_config_refuses_to_resume(reference: Path, tmp_path: Path) -> None:
    collect(TINY, tmp_path, progress=False)
    before = (tmp_path / "manifest.json").read_bytes()
    other = CollectConfig(**{**TINY.to_dict(), "agent_counts": (2, 5), "seed": 1})
    with pytest.raises(ValueError, match="different collect config"):
        collect(other, tmp_path, progress=False)
    assert (tmp_path / "manifest.json").read_bytes() == before


def test_bad_manifest_on_resume(tmp_path: Path) -> None:
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"manifest\.json"):
        collect(TINY, tmp_path, progress=False)


def test_episode_ending_early_records_fewer_maps(tmp_path: Path) -> None:
    config = CollectConfig(agent_counts=(2,), episodes_per_count=2, steps_per_episode=8,
                           episodes_per_shard=2, env_options={"goal_radius": 3.0})
    manifest = collect(config, tmp_path, progress=False)
    (entry,) = manifest["shards"]
    assert entry["episode_frames"] == [1, 1] and entry["n_frames"] == 2
    arrays = read_shard(tmp_path / entry["file"])
    assert arrays["maps"].shape == (2, 64, 64, 3)
    np.testing.assert_array_equal(arrays["step"], [1, 1])


def test_env_options_reach_the_env(tmp_path: Path) -> None:
    config = CollectConfig(agent_counts=(3,), episodes_per_count=1, steps_per_episode=2,
                           env_options={"map_resolution": 32, "half_size": 2.0})
    manifest = collect(config, tmp_path, progress=False)
    assert manifest["map_size"] == 32
    arrays = read_shard(tmp_path / manifest["shards"][0]["file"])
    assert arrays["maps"].shape == (2, 32, 32, 3)


def test_presets() -> None:
    assert collect_preset("thesis") is COLLECT_PRESETS["thesis"]
    assert COLLECT_PRESETS["thesis"].n_frames == 1_032_192
    with pytest.raises(ValueError, match="unknown collect preset"):
        collect_preset("nope")


def test_no_temp_files_and_atomic_names(reference: Path) -> None:
    assert not [name for name in os.listdir(reference) if name.endswith(".tmp")]


# --- scenario families ----------------------------------------------------------------------
# sha256 of each shard's arrays (name, then bytes, in sorted name order) for TINY, computed with
# the code before families existed (main 0198a35): the default scenarios=("open",) must keep
# every map and ground-truth value. Array bytes rather than file bytes: zlib's output may
# differ between zlib builds, the arrays may not.
_TINY_ARRAY_SHA256 = {
    "shard-00000-n002.npz": "ecc6e8dd513d83cfe5b87418682b44c9d7e1a9b9da535f0a5648c6498bf37e1a",
    "shard-00001-n002.npz": "844d9e2c02d829ac9a16a76f93e03b7f07eecc7684b034ce9586eceea82aa0a1",
    "shard-00002-n005.npz": "6ffb37045c103697ade2c55e642064ade5ad12801c0983611a295ab28dcb4b22",
    "shard-00003-n005.npz": "f95671c668e4322846611c82ca3e296d0c1498972f9f100a2f28235b182bc5cf",
}


def test_default_family_keeps_the_collection_before_families(reference: Path) -> None:
    import hashlib

    manifest = read_manifest(reference)
    assert TINY.scenarios == ("open",)
    digests = {}
    for entry in manifest["shards"]:
        assert entry["scenario"] == "open"
        arrays = read_shard(reference / entry["file"])
        digest = hashlib.sha256()
        for name in sorted(arrays):
            digest.update(name.encode())
            digest.update(arrays[name].tobytes())
        digests[entry["file"]] = digest.hexdigest()
    assert digests == _TINY_ARRAY_SHA256


def test_manifest_without_families_resumes_as_open(reference: Path, tmp_path: Path) -> None:
    for path in reference.iterdir():
        (tmp_path / path.name).write_bytes(path.read_bytes())
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    del manifest["config"]["scenarios"]  # as written before families
    for entry in manifest["shards"]:
        del entry["scenario"]
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    from wm_encoder.dataset import MapDataset

    dataset = MapDataset(tmp_path)
    assert dataset.config == TINY
    assert set(dataset.subset(dataset.episode_ids).frame_scenarios()) == {"open"}
    logged: list[str] = []
    resumed = collect(TINY, tmp_path, progress=False, log=logged.append)
    assert not logged  # every shard kept: nothing recollected
    assert [s["sha256"] for s in resumed["shards"]] == \
        [s["sha256"] for s in read_manifest(reference)["shards"]]


FAMILIES = CollectConfig(agent_counts=(2, 3), episodes_per_count=1, steps_per_episode=2,
                         episodes_per_shard=1, scenarios=("open", "dense", "rooms"))


def test_families_each_get_their_groups(tmp_path: Path) -> None:
    from wm_encoder.dataset import MapDataset

    capacity = mapf_env.max_agents(mapf_env.NavigationConfig.from_options(scenario="dense"))
    manifest = collect(FAMILIES, tmp_path, progress=False)
    assert [(s["scenario"], s["n_agents"]) for s in manifest["shards"]] == [
        ("open", 2), ("open", 3), ("dense", capacity), ("rooms", 2), ("rooms", 3)]
    assert [s["file"] for s in manifest["shards"]][2:4] == [
        f"shard-00002-dense-n{capacity:03d}.npz", "shard-00003-rooms-n002.npz"]
    assert FAMILIES.n_frames == sum(s["n_frames"] for s in manifest["shards"]) == 10
    arrays = {(s["scenario"], s["n_agents"]): read_shard(tmp_path / s["file"])
              for s in manifest["shards"]}
    inside = (slice(None), slice(2, -2), slice(2, -2), 2)  # obstacle channel, border walls off
    assert not arrays["open", 2]["maps"][inside].any()  # the open map has no obstacles
    assert arrays["rooms", 2]["maps"][inside].any()  # the rooms' walls are drawn
    assert arrays["dense", capacity]["occupancy"].sum(axis=(1, 2)).tolist() == [capacity] * 2
    # same N and episode index, other family: other seed, other start
    assert not np.array_equal(arrays["open", 2]["maps"][..., 0], arrays["rooms", 2]["maps"][..., 0])
    dataset = MapDataset(tmp_path)
    assert dataset.config == FAMILIES
    names = dataset.subset(dataset.episode_ids).frame_scenarios()
    assert names.tolist() == ["open"] * 4 + ["dense"] * 2 + ["rooms"] * 4
    again = tmp_path / "again"
    collect(FAMILIES, again, progress=False)
    _assert_same(_arrays(again), _arrays(tmp_path))


def test_scenarios_are_validated(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"scenarios must be .*'bottleneck'.*got \['mazes'\]"):
        collect(CollectConfig(scenarios=("open", "mazes")), tmp_path / "bad", progress=False)
    assert not (tmp_path / "bad").exists() or not any((tmp_path / "bad").iterdir())
    with pytest.raises(ValueError, match="scenarios must be"):
        CollectConfig(scenarios=("open", "open"))
    with pytest.raises(ValueError, match="scenarios must be"):
        CollectConfig(scenarios="rooms")
    with pytest.raises(ValueError, match=r"env_options must not set \['scenario'\]"):
        CollectConfig(env_options={"scenario": "rooms"})


def test_count_over_a_familys_capacity_is_refused_before_any_work(tmp_path: Path) -> None:
    limit = mapf_env.max_agents(mapf_env.NavigationConfig.from_options(scenario="obstacles"))
    config = CollectConfig(agent_counts=(2, limit + 1), episodes_per_count=1,
                           steps_per_episode=1, scenarios=("open", "obstacles"))
    with pytest.raises(ValueError, match=rf"\[{limit + 1}\] exceed scenario 'obstacles'"):
        collect(config, tmp_path / "data", progress=False)
    assert not (tmp_path / "data").exists()


def test_families_preset() -> None:
    config = COLLECT_PRESETS["families-cpu"]
    assert set(config.scenarios) == set(mapf_env.SCENARIOS)
    assert config.n_frames == (4 * 6 + 1) * 4 * 32
    assert [n for family, n in collect_module.family_counts(config) if family == "dense"] == \
        [mapf_env.max_agents(mapf_env.NavigationConfig.from_options(scenario="dense"))]
