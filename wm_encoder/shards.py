"""The on-disk format of a map collection: shard files and the manifest beside them.

A collection is a folder holding ``manifest.json`` and shard files. Each shard is a zip of
``.npy`` arrays, exactly what ``np.savez_compressed`` writes (so ``np.load(path,
allow_pickle=False)`` reads it), holding the F frames of a few whole episodes:

- ``maps``: uint8 (F, S, S, 3), ``env.state()`` after each step;
- ``episode_id``: int64 (F,), the global episode id (position in the collection plan);
- ``step``: int32 (F,), env steps taken since reset when the map was drawn (1..T);
- ``n_agents``: int32 (F,), the number of robots N;
- ``occupancy``: uint16 (F, c, c), robots per cell of a c x c grid over the world square,
  row 0 at the top as in the map (``row = floor((half_size - y) / (2 half_size) * c)``);
- ``mean_goal_distance``: float32 (F,), the mean over robots of the Euclidean distance
  between goal and position.

``manifest.json`` (JSON, never pickle) records the format name and version, the
`CollectConfig`, the map size S, the grid size c, whether the collection is complete, and per
shard its file name, scenario family, N, episode ids, frames per episode, frames, byte size and
sha256. A shard holds the maps of one family and one N; a shard entry without ``scenario``
(written before families existed) holds the open map's, so older collections read unchanged.

Why our own zip writer rather than ``np.savez_compressed``: it lets us choose the zlib level
(the collection's cost is split between the simulator and compression) and fixes the zip
entries' timestamps, so the same arrays always give the same bytes and the same sha256.
Why our own reader rather than ``np.load``: a field is decompressed only when asked for, and
the other fields' shapes are still checked from their ``.npy`` headers, so probe ground truth
is read without inflating the maps; every member is read to its end, so zip's CRC-32 catches
corrupted bytes. Nothing is ever unpickled: object arrays are rejected.

Every write is atomic (temporary name in the same folder, fsync, ``os.replace``): a crash
leaves either the old file or the new one, never half of one.
"""

from __future__ import annotations

import io
import json
import zipfile
import zlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from mapf_common.files import file_sha256, write_atomic
from mapf_common.headers import check_header

__all__ = [
    "COMPRESS_LEVEL",
    "FIELDS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "GROUND_TRUTH_FIELDS",
    "MANIFEST_NAME",
    "check_shards",
    "file_sha256",
    "read_manifest",
    "read_shard",
    "shard_fault",
    "shard_problem",
    "shard_scenario",
    "shard_shapes",
    "verify_collection",
    "write_manifest",
    "write_shard",
]

FORMAT_NAME = "wm_encoder.map_shards"
FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
COMPRESS_LEVEL = 6
"""zlib level of the shard members (that of ``np.savez_compressed``); see the benchmark."""

FIELDS: dict[str, np.dtype] = {
    "maps": np.dtype(np.uint8),
    "episode_id": np.dtype(np.int64),
    "step": np.dtype(np.int32),
    "n_agents": np.dtype(np.int32),
    "occupancy": np.dtype(np.uint16),
    "mean_goal_distance": np.dtype(np.float32),
}
"""Every array of a shard and its dtype."""

GROUND_TRUTH_FIELDS = ("episode_id", "step", "n_agents", "occupancy", "mean_goal_distance")
"""The small arrays: everything but the maps."""

_NDIM = {"maps": 4, "occupancy": 3}  # the others are 1-D
_SHARD_KEYS = {"file": str, "n_agents": int, "episode_ids": list, "episode_frames": list,
               "n_frames": int, "bytes": int, "sha256": str}


# --- shards -------------------------------------------------------------------------------
def _check_arrays(arrays: dict[str, np.ndarray], where: str) -> int:
    """Validate dtypes, ranks, square shapes and a common frame count F; return F."""
    lengths = set()
    for name, array in arrays.items():
        if name not in FIELDS:
            raise ValueError(f"{where}: unknown array {name!r}; shards hold {sorted(FIELDS)}")
        if array.dtype != FIELDS[name]:
            raise ValueError(f"{where}: {name} has dtype {array.dtype}, expected "
                             f"{FIELDS[name]}")
        shape = array.shape
        if len(shape) != _NDIM.get(name, 1):
            raise ValueError(f"{where}: {name} has shape {shape}, expected "
                             f"{_NDIM.get(name, 1)} dimensions")
        if name == "maps" and (shape[1] != shape[2] or shape[3] != 3 or shape[1] < 1):
            raise ValueError(f"{where}: maps has shape {shape}, expected (F, S, S, 3)")
        if name == "occupancy" and (shape[1] != shape[2] or shape[1] < 1):
            raise ValueError(f"{where}: occupancy has shape {shape}, expected (F, c, c)")
        lengths.add(shape[0])
    if len(lengths) > 1:
        counts = {name: array.shape[0] for name, array in arrays.items()}
        raise ValueError(f"{where}: arrays disagree on the number of frames: {counts}")
    return lengths.pop() if lengths else 0


def write_shard(path: str | Path, arrays: dict[str, np.ndarray],
                compresslevel: int = COMPRESS_LEVEL) -> None:
    """Write one shard atomically; `arrays` must hold every field of `FIELDS`, exact dtypes."""
    path = Path(path)
    missing = sorted(set(FIELDS) - set(arrays))
    if missing:
        raise ValueError(f"{path}: write_shard needs every field; missing {missing}")
    _check_arrays(arrays, str(path))

    def write(handle: Any) -> None:
        with zipfile.ZipFile(handle, "w", allowZip64=True) as archive:
            for name in (*GROUND_TRUTH_FIELDS, "maps"):
                buffer = io.BytesIO()
                np.lib.format.write_array(buffer, np.ascontiguousarray(arrays[name]),
                                          allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.external_attr = 0o644 << 16
                archive.writestr(info, buffer.getbuffer(), compress_type=zipfile.ZIP_DEFLATED,
                                 compresslevel=compresslevel)

    write_atomic(path, write)


def _read_header(member: Any) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype from an open ``.npy`` stream, which is left at the data."""
    version = np.lib.format.read_magic(member)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(member)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(member)
    else:
        raise ValueError(f"unsupported .npy version {version}")
    if fortran:
        raise ValueError("Fortran-ordered array")
    if dtype.hasobject:
        raise ValueError("object array (would need unpickling)")
    return shape, dtype


def _read_member(archive: zipfile.ZipFile, name: str, data: bool) -> np.ndarray:
    """One array (``data=True``) or a zero-strided stand-in with its shape and dtype."""
    with archive.open(f"{name}.npy") as member:
        shape, dtype = _read_header(member)
        if not data:
            return np.broadcast_to(np.zeros((), dtype), shape)
        array = np.empty(shape, dtype)
        if array.nbytes:
            count = member.readinto(memoryview(array).cast("B"))
            if count != array.nbytes:
                raise ValueError(f"{name} is truncated: {count} of {array.nbytes} bytes")
        if member.read(1):  # reading to the end also makes zipfile check the CRC-32
            raise ValueError(f"{name} has data beyond its shape {shape}")
    return array


def _load(path: Path, wanted: list[str]) -> dict[str, np.ndarray]:
    """Every field of a shard: the `wanted` ones read, the others as header-only stand-ins."""
    unknown = sorted(set(wanted) - set(FIELDS))
    if unknown:
        raise ValueError(f"unknown shard fields {unknown}; shards hold {sorted(FIELDS)}")
    if not path.is_file():
        raise ValueError(f"shard {path} is missing")
    try:
        with zipfile.ZipFile(path) as archive:
            members = set(archive.namelist())
            missing = [name for name in FIELDS if f"{name}.npy" not in members]
            if missing:
                raise ValueError(f"missing arrays {missing}")
            arrays = {name: _read_member(archive, name, name in wanted) for name in FIELDS}
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile, zlib.error) as error:
        raise ValueError(f"shard {path} is unreadable or corrupted: {error}") from error
    _check_arrays(arrays, f"shard {path}")
    return arrays


def read_shard(path: str | Path, fields: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """The requested arrays of a shard (all when `fields` is None), validated.

    Only the requested fields are decompressed; the others' headers are still checked for
    shape, dtype and frame count. A missing, truncated or corrupted file, or arrays that do not
    match the format, raise ``ValueError`` naming the file.
    """
    wanted = list(FIELDS) if fields is None else list(dict.fromkeys(fields))
    arrays = _load(Path(path), wanted)
    return {name: arrays[name] for name in wanted}


def shard_shapes(path: str | Path) -> dict[str, tuple[int, ...]]:
    """Shapes of every array of a shard, validated from the headers alone (nothing inflated)."""
    return {name: array.shape for name, array in _load(Path(path), []).items()}


# --- manifest -----------------------------------------------------------------------------
def write_manifest(root: str | Path, manifest: dict[str, Any]) -> None:
    """Write ``root/manifest.json`` atomically (validated first)."""
    path = Path(root) / MANIFEST_NAME
    _validate_manifest(manifest, path)
    text = json.dumps(manifest, indent=1, sort_keys=False) + "\n"
    write_atomic(path, text.encode())


def read_manifest(root: str | Path) -> dict[str, Any]:
    """The validated manifest of a collection; ``ValueError`` naming the file if it is bad."""
    path = Path(root) / MANIFEST_NAME
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError as error:
        raise ValueError(f"{path} does not exist: {root} is not a map collection (run "
                         "wm_encoder.collect first)") from error
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{path} is not valid JSON: {error}") from error
    _validate_manifest(manifest, path)
    return manifest


def _validate_manifest(manifest: Any, path: Path) -> None:
    """Format, version and the type of every entry; raises ``ValueError`` naming `path`."""
    from wm_encoder.config import CollectConfig

    def bad(reason: str) -> ValueError:
        return ValueError(f"{path}: {reason}")

    check_header(manifest, path, "wm_encoder shard manifest", FORMAT_NAME, FORMAT_VERSION)
    try:
        config = CollectConfig.from_dict(manifest["config"])
    except (KeyError, TypeError, ValueError) as error:
        raise bad(f"invalid config: {error!r}") from error
    for key in ("map_size", "occupancy_cells"):
        if not isinstance(manifest.get(key), int) or manifest[key] < 1:
            raise bad(f"{key} must be a positive int, got {manifest.get(key)!r}")
    if not isinstance(manifest.get("complete"), bool):
        raise bad("complete must be true or false")
    shards = manifest.get("shards")
    if not isinstance(shards, list):
        raise bad("shards must be a list")
    files, episodes = set(), set()
    for position, shard in enumerate(shards):
        if not isinstance(shard, dict) or any(
                not isinstance(shard.get(k), t) or isinstance(shard.get(k), bool)
                for k, t in _SHARD_KEYS.items()):
            raise bad(f"shard entry {position} must have {sorted(_SHARD_KEYS)} of types "
                      f"{[t.__name__ for t in _SHARD_KEYS.values()]}")
        name = shard["file"]
        if shard_scenario(shard) not in config.scenarios:
            raise bad(f"shard entry {position}: scenario {shard.get('scenario')!r} is not one "
                      f"of the config's scenarios {list(config.scenarios)}")
        if Path(name).name != name or name in ("", ".", "..") or name == MANIFEST_NAME:
            raise bad(f"shard entry {position}: file {name!r} must be a plain file name")
        if name in files:
            raise bad(f"shard {name} is listed twice")
        files.add(name)
        ids, frames = shard["episode_ids"], shard["episode_frames"]
        if (len(ids) != len(frames) or not all(isinstance(i, int) for i in ids + frames)
                or any(f < 0 for f in frames) or sum(frames) != shard["n_frames"]):
            raise bad(f"shard {name}: episode_ids and episode_frames must be int lists of one "
                      "length whose frames sum to n_frames")
        if episodes & set(ids) or len(set(ids)) != len(ids):
            raise bad(f"shard {name}: an episode id appears twice in the collection")
        episodes.update(ids)


def shard_scenario(entry: dict[str, Any]) -> str:
    """The scenario family of a manifest's shard entry: ``open`` when it records none."""
    return entry.get("scenario", "open")


def shard_fault(root: str | Path, entry: dict[str, Any], verify: bool = False) -> str | None:
    """How a manifest entry's file differs from the record, or None when it matches.

    In a few words ("missing", "size ...", "sha256 ..."); `verify` also hashes the file.
    """
    path = Path(root) / entry["file"]
    try:
        size = path.stat().st_size
    except OSError:
        return "missing"
    if size != entry["bytes"]:
        return f"size {size}, manifest says {entry['bytes']}"
    if verify:
        digest = file_sha256(path)
        if digest != entry["sha256"]:
            return f"checksum mismatch (sha256 {digest}, manifest says {entry['sha256']})"
    return None


def shard_problem(root: str | Path, entry: dict[str, Any], verify: bool = False) -> str | None:
    """Why a manifest entry's file is not as recorded, or None when it is."""
    fault = shard_fault(root, entry, verify)
    if fault is None:
        return None
    where = f"shard {Path(root) / entry['file']} listed in {MANIFEST_NAME}"
    if fault == "missing":
        return f"{where} is missing"
    if fault.startswith("size"):
        return f"{where} has {fault}"
    return f"{where}: {fault}"


def check_shards(root: str | Path, manifest: dict[str, Any], verify: bool = False) -> None:
    """Raise ``ValueError`` unless every listed shard exists with the recorded size.

    With ``verify=True``, the recorded sha256 is checked too.
    """
    for entry in manifest["shards"]:
        problem = shard_problem(root, entry, verify)
        if problem:
            raise ValueError(problem)


def verify_collection(root: str | Path) -> tuple[dict[str, Any], dict[str, str]]:
    """Check the size and sha256 of every shard ``root/manifest.json`` lists.

    Each file is read once, about 0.11 s per 100 MB here. Returns (the manifest, {file name: fault}
    of the shards that do not match); ``ValueError`` if the manifest itself is bad.
    """
    manifest = read_manifest(root)
    faults = {entry["file"]: fault for entry in manifest["shards"]
              if (fault := shard_fault(root, entry, verify=True)) is not None}
    return manifest, faults
