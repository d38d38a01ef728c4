"""Fixtures shared by the sb3_ext tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import mapf_env
from wm_encoder.config import ModelConfig, TrainConfig
from wm_encoder.export import export_encoder
from wm_encoder.sources import ArrayMapSource
from wm_encoder.training import train as train_world_model

TINY_MAP = 16
"""Map size of the tiny encoder (env option ``map_resolution``)."""
TINY_ENCODER = ModelConfig(map_size=TINY_MAP, channels=(4, 8, 8, 8), hidden_dim=16,
                           latent_dim=8)


@pytest.fixture(scope="session")
def encoder_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny frozen-encoder file for 16x16 maps: one wm_encoder training step, exported."""
    out = tmp_path_factory.mktemp("world_model")
    env = mapf_env.parallel_env(n_agents=3, map_resolution=TINY_MAP)
    env.reset(seed=0)
    source = ArrayMapSource(np.stack([env.state()] * 4))
    config = TrainConfig(steps=1, batch_size=2, eval_every=1, eval_batches=1,
                         checkpoint_every=1, figure_steps=(), device="cpu")
    train_world_model(TINY_ENCODER, config, source, source, out, progress=False)
    return export_encoder(out / "checkpoint.pt", out / "encoder.pt")
