"""Memory stays flat over many resets: pymunk's native batch buffers are freed with the world."""

from __future__ import annotations

import gc
import pathlib

import numpy as np
import pytest

import mapf_env
from mapf_env.world import NativeBuffer

STATUS = pathlib.Path("/proc/self/status")
pytestmark = pytest.mark.skipif(not STATUS.exists(), reason="reads VmRSS from /proc")


def _rss_kib() -> int:
    """Resident set size of this process in KiB (VmRSS)."""
    for line in STATUS.read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS line in /proc/self/status")


def test_many_resets_keep_memory_flat() -> None:
    # Before NativeBuffer every reset leaked the world's three pymunk.batch.Buffer arrays,
    # about 0.5 KiB per reset-and-step at 2 robots: about 3 MiB over these 6000 resets.
    env = mapf_env.parallel_env(n_agents=2)
    zeros = {agent: np.zeros(2) for agent in env.possible_agents}
    for seed in range(1000):  # warm-up: allocator arenas, caches
        env.reset(seed=seed)
        env.step(zeros)
    gc.collect()
    before = _rss_kib()
    for seed in range(6000):
        env.reset(seed=seed)
        env.step(zeros)
    gc.collect()
    growth = _rss_kib() - before
    assert growth < 1024, f"RSS grew by {growth} KiB over 6000 resets"


def test_native_buffers_bound_to_numpy_memory_are_freed() -> None:
    records = np.zeros((64, 2))
    for _ in range(20_000):  # warm-up
        NativeBuffer().set_float_buf(records)
    gc.collect()
    before = _rss_kib()
    for _ in range(100_000):  # a plain pymunk Buffer leaks about 140 B each: 13 MiB
        buffer = NativeBuffer()
        buffer.set_float_buf(records)
        buffer.set_int_buf(np.zeros(4, dtype=np.uintp))
    del buffer
    gc.collect()
    growth = _rss_kib() - before
    assert growth < 2048, f"RSS grew by {growth} KiB over 100k buffers"
    records += 1.0  # the numpy memory the buffers were bound to is still ours (never freed)
    assert (records == 1.0).all()
