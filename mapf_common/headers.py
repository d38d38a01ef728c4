"""The one format/version check of our file formats.

Every file we write and read back (run configs, model records, VecNormalize statistics,
encoder files, world-model checkpoints, shard manifests) starts with a header: a ``"format"``
string naming what the file is and an integer ``"version"`` of that format. A reader calls
`check_header` on the parsed content before it reads anything else, so that another file, an
older or a newer format is refused with one message that names the file, what was expected and
what was found:

- ``<path>: not a <kind> (expected format 'x', found 'y')``
- ``<path>: unsupported <kind> version 2 (supported: 1)``
"""

from __future__ import annotations

import os
from typing import Any


def check_header(data: Any, path: str | os.PathLike, kind: str, file_format: str,
                 version: int) -> dict[str, Any]:
    """`data` itself when it is a dict with ``"format"`` `file_format` and ``"version"`` `version`.

    Args:
        data: the parsed file (JSON, or what ``torch.load(weights_only=True)`` returned).
        path: the file, named in the message.
        kind: what the file is, in words ("wm_encoder checkpoint", "sb3_ext run config").
        file_format: the expected ``"format"``.
        version: the supported ``"version"``.

    Raises:
        ValueError: naming `path` when `data` is not a dict, its format differs or its version
            is not `version`.
    """
    if not isinstance(data, dict):
        raise ValueError(f"{path}: not a {kind} (expected format {file_format!r}, found "
                         f"{type(data).__name__})")
    if data.get("format") != file_format:
        raise ValueError(f"{path}: not a {kind} (expected format {file_format!r}, found "
                         f"{data.get('format')!r})")
    if data.get("version") != version:
        raise ValueError(f"{path}: unsupported {kind} version {data.get('version')!r} "
                         f"(supported: {version})")
    return data
