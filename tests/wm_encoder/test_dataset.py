"""The shard format's error handling and `MapDataset`: splits, batches, passes, ground truth."""

from __future__ import annotations

import json
import re
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

import wm_encoder.dataset as dataset_module
from wm_encoder.collect import collect
from wm_encoder.config import CollectConfig
from wm_encoder.dataset import MapDataset, split_episodes
from wm_encoder.shards import (
    GROUND_TRUTH_FIELDS,
    read_manifest,
    read_shard,
    shard_shapes,
    write_manifest,
    write_shard,
)
from wm_encoder.sources import MapSource

TINY = CollectConfig(agent_counts=(2, 5), episodes_per_count=3, steps_per_episode=8,
                     episodes_per_shard=2)


@pytest.fixture(scope="module")
def collected(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("collected")
    collect(TINY, root, progress=False)
    return root


@pytest.fixture
def copy(collected: Path, tmp_path: Path) -> Path:
    """A private copy of the collection, to damage."""
    return Path(shutil.copytree(collected, tmp_path / "copy"))


def _named(path: Path) -> str:
    """A regex matching the path literally."""
    return re.escape(str(path))


def _all_frames(root: Path) -> dict[str, np.ndarray]:
    shards = [read_shard(root / s["file"]) for s in read_manifest(root)["shards"]]
    return {k: np.concatenate([s[k] for s in shards]) for k in shards[0]}


def _corrupt_maps_member(path: Path) -> None:
    """Flip bytes in the middle of the compressed maps, keeping the file size."""
    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo("maps.npy")
    data = bytearray(path.read_bytes())
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    middle = start + info.compress_size // 2
    data[middle:middle + 8] = bytes(255 - b for b in data[middle:middle + 8])
    path.write_bytes(bytes(data))


# --- shard files and manifest -------------------------------------------------------------
def test_read_only_requested_fields(collected: Path) -> None:
    path = collected / read_manifest(collected)["shards"][0]["file"]
    arrays = read_shard(path, ["occupancy", "n_agents"])
    assert list(arrays) == ["occupancy", "n_agents"]
    assert shard_shapes(path)["maps"] == (16, 64, 64, 3)
    with pytest.raises(ValueError, match="unknown shard fields"):
        read_shard(path, ["pixels"])


def test_truncated_shard(copy: Path) -> None:
    entry = read_manifest(copy)["shards"][0]
    path = copy / entry["file"]
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(ValueError, match=f"shard {_named(path)}.*corrupted"):
        read_shard(path)
    size = entry["bytes"]
    with pytest.raises(ValueError, match=f"{_named(path)}.*has size {size - 100}, manifest says "
                                         f"{size}"):
        MapDataset(copy)


def test_corrupted_shard_found_at_access_and_by_verify(copy: Path) -> None:
    entry = read_manifest(copy)["shards"][0]
    path = copy / entry["file"]
    _corrupt_maps_member(path)
    with pytest.raises(ValueError, match=f"{_named(path)}.*checksum mismatch"):
        MapDataset(copy, verify=True)
    dataset = MapDataset(copy)  # sizes still match
    assert read_shard(path, GROUND_TRUTH_FIELDS)["n_agents"].shape == (16,)  # maps untouched
    with pytest.raises(ValueError, match=f"shard {_named(path)}"):
        read_shard(path)
    subset = dataset.subset(entry["episode_ids"])
    with pytest.raises(ValueError, match=f"shard {_named(path)}"):
        subset.batch(0, 4, 0)
    with pytest.raises(ValueError, match=f"shard {_named(path)}"):
        list(subset.iterate(4))


def test_missing_shard(copy: Path) -> None:
    entry = read_manifest(copy)["shards"][2]
    (copy / entry["file"]).unlink()
    with pytest.raises(ValueError, match=f"{_named(copy / entry['file'])} listed in "
                                         r"manifest\.json is missing"):
        MapDataset(copy)


def test_shard_deleted_after_opening(copy: Path) -> None:
    dataset = MapDataset(copy)
    path = copy / dataset.shards[0]["file"]
    path.unlink()
    with pytest.raises(ValueError, match=f"shard {_named(path)} is missing"):
        dataset.subset(dataset.episode_ids).ground_truth()


def test_manifest_size_mismatch(copy: Path) -> None:
    manifest = read_manifest(copy)
    manifest["shards"][1]["bytes"] += 1
    write_manifest(copy, manifest)
    with pytest.raises(ValueError, match=f"{manifest['shards'][1]['file']} listed in "
                                         "manifest.json has size"):
        MapDataset(copy)


def test_shard_not_matching_its_entry(copy: Path) -> None:
    manifest = read_manifest(copy)
    first, second = manifest["shards"][0], manifest["shards"][2]
    shutil.copyfile(copy / second["file"], copy / first["file"])  # another shard's file
    first["bytes"] = (copy / first["file"]).stat().st_size
    write_manifest(copy, manifest)
    dataset = MapDataset(copy)
    with pytest.raises(ValueError, match="does not hold the episodes"):
        dataset.subset(first["episode_ids"]).batch(0, 2, 0)


@pytest.mark.parametrize("text, message", [
    ("{not json", "not valid JSON"),
    ('{"format": "something else"}', r"not a wm_encoder shard manifest \(expected format "
                                     r"'wm_encoder\.map_shards', found 'something else'\)"),
    ("[1, 2]", r"not a wm_encoder shard manifest \(.*found list\)"),
])
def test_bad_manifest(copy: Path, text: str, message: str) -> None:
    (copy / "manifest.json").write_text(text)
    with pytest.raises(ValueError, match=f"{_named(copy / 'manifest.json')}.*{message}"):
        MapDataset(copy)


def test_manifest_with_path_in_file_name(copy: Path) -> None:
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["shards"][0]["file"] = "../elsewhere.npz"
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="plain file name"):
        MapDataset(copy)


def test_no_manifest(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"manifest\.json does not exist"):
        MapDataset(tmp_path)


def test_write_shard_is_atomic(collected: Path, tmp_path: Path,
                               monkeypatch: pytest.MonkeyPatch) -> None:
    arrays = read_shard(collected / read_manifest(collected)["shards"][0]["file"])
    target = tmp_path / "shard.npz"
    write_shard(target, arrays)
    before = target.read_bytes()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np.lib.format, "write_array", broken)
    with pytest.raises(OSError, match="disk full"):
        write_shard(target, arrays)
    assert target.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == [
        "shard.npz"]


def test_write_shard_validates(tmp_path: Path, collected: Path) -> None:
    arrays = read_shard(collected / read_manifest(collected)["shards"][0]["file"])
    with pytest.raises(ValueError, match="step has dtype int64"):
        write_shard(tmp_path / "x.npz", {**arrays, "step": arrays["step"].astype(np.int64)})
    with pytest.raises(ValueError, match="disagree on the number of frames"):
        write_shard(tmp_path / "x.npz", {**arrays, "n_agents": arrays["n_agents"][:3]})
    with pytest.raises(ValueError, match="missing"):
        write_shard(tmp_path / "x.npz", {"maps": arrays["maps"]})


# --- dataset ------------------------------------------------------------------------------
def test_dataset_attributes(collected: Path) -> None:
    dataset = MapDataset(collected, verify=True)
    assert dataset.config == TINY and dataset.map_size == 64 and dataset.complete
    assert dataset.n_frames == len(dataset) == 48
    np.testing.assert_array_equal(dataset.episode_ids, np.arange(6))
    assert dataset.episode_ids.dtype == np.int64


def test_split_sizes_and_disjointness(collected: Path) -> None:
    dataset = MapDataset(collected)
    train, val = dataset.split(val_fraction=0.34, seed=3)
    assert len(val.episode_ids) == 2 and len(train.episode_ids) == 4
    assert not set(train.episode_ids) & set(val.episode_ids)
    assert set(train.episode_ids) | set(val.episode_ids) == set(range(6))
    assert len(train) + len(val) == 48 and len(val) == 16
    _, again_val = dataset.split(val_fraction=0.34, seed=3)
    np.testing.assert_array_equal(again_val.episode_ids, val.episode_ids)
    assert isinstance(train, MapSource)


def test_split_of_the_thesis_collection() -> None:
    train, val = split_episodes(range(8064), 0.1, seed=0)
    assert (len(train), len(val)) == (7258, 806)
    assert np.intersect1d(train, val).size == 0 and np.union1d(train, val).size == 8064
    _, other_val = split_episodes(range(8064), 0.1, seed=1)
    assert not np.array_equal(val, other_val)
    with pytest.raises(ValueError, match="both splits"):
        split_episodes(range(3), 0.1)
    with pytest.raises(ValueError, match="val_fraction"):
        split_episodes(range(30), 1.0)


def test_subset_of_unknown_episode(collected: Path) -> None:
    with pytest.raises(ValueError, match=r"episode ids \[99\]"):
        MapDataset(collected).subset([1, 99])


def test_batch_deterministic_and_from_the_subset_only(collected: Path) -> None:
    dataset = MapDataset(collected)
    frames = _all_frames(collected)
    train, val = dataset.split(val_fraction=0.34, seed=0)
    for subset, other in ((train, val), (val, train)):
        first = subset.batch(5, 6, seed=1)
        assert first.shape == (6, 64, 64, 3) and first.dtype == np.uint8
        fresh = dataset.subset(subset.episode_ids)  # a new object: no cache, same answer
        np.testing.assert_array_equal(fresh.batch(5, 6, seed=1), first)
        assert not np.array_equal(subset.batch(6, 6, seed=1), first)
        assert not np.array_equal(subset.batch(5, 6, seed=2), first)
        offsets = np.cumsum([0] + [s["n_frames"] for s in dataset.shards])
        seen_shards = set()
        for step in range(60):
            shards, rows = subset.sample_indices(step, 6, seed=1)
            seen_shards.update(shards.tolist())
            index = offsets[shards] + rows
            episodes = frames["episode_id"][index]
            assert np.isin(episodes, subset.episode_ids).all()
            assert not np.isin(episodes, other.episode_ids).any()
            if step % 20 == 0:
                np.testing.assert_array_equal(subset.batch(step, 6, seed=1),
                                              frames["maps"][index])
        holding = {i for i, s in enumerate(dataset.shards)
                   if set(s["episode_ids"]) & set(subset.episode_ids.tolist())}
        assert seen_shards == holding


def test_every_frame_reachable_by_batch(collected: Path) -> None:
    subset = MapDataset(collected).subset(range(6))
    assert subset.group_size == 4 and subset.steps_per_block(4) == 12
    seen = set()
    for step in range(300):
        shards, rows = subset.sample_indices(step, 4, seed=0)
        seen.update(zip(shards.tolist(), rows.tolist(), strict=True))
    assert len(seen) == 48


def test_batch_larger_than_a_group(collected: Path) -> None:
    subset = MapDataset(collected).subset([5])  # 8 frames
    assert subset.batch(0, 20, seed=0).shape == (20, 64, 64, 3)
    with pytest.raises(ValueError, match="need step >= 0"):
        subset.batch(-1, 4, 0)


def test_iterate_covers_every_frame_once(collected: Path) -> None:
    dataset = MapDataset(collected)
    frames = _all_frames(collected)
    train, _ = dataset.split(val_fraction=0.34, seed=0)
    chunks = list(train.iterate(5, fields=("maps", "episode_id", "step")))
    assert all(len(c["maps"]) == 5 for c in chunks[:-1]) and 1 <= len(chunks[-1]["maps"]) <= 5
    keys = [(e, s) for c in chunks for e, s in zip(c["episode_id"], c["step"], strict=True)]
    assert len(keys) == len(set(keys)) == len(train)
    mask = np.isin(frames["episode_id"], train.episode_ids)
    np.testing.assert_array_equal(np.concatenate([c["maps"] for c in chunks]),
                                  frames["maps"][mask])
    truth = train.ground_truth()
    np.testing.assert_array_equal(truth["episode_id"], [k[0] for k in keys])
    np.testing.assert_array_equal(truth["step"], [k[1] for k in keys])
    with pytest.raises(ValueError, match="fields"):
        next(train.iterate(5, fields=("pixels",)))


def test_ground_truth_without_maps(collected: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    dataset = MapDataset(collected)
    subset = dataset.subset([0, 3, 4])
    real_read = dataset_module.read_shard

    def no_maps(path, fields=None):
        assert fields is not None and "maps" not in fields
        return real_read(path, fields)

    monkeypatch.setattr(dataset_module, "read_shard", no_maps)
    truth = subset.ground_truth()
    assert set(truth) == set(GROUND_TRUTH_FIELDS)
    assert len(truth["n_agents"]) == len(subset) == 24
    np.testing.assert_array_equal(truth["n_agents"], [2] * 8 + [5] * 16)
    np.testing.assert_array_equal(truth["occupancy"].sum(axis=(1, 2)), truth["n_agents"])
    assert (truth["mean_goal_distance"] > 0).all()
    np.testing.assert_array_equal(np.unique(truth["episode_id"]), [0, 3, 4])
