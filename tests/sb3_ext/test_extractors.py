"""Map → h through the run's MapToLatent and its SB3 extractor: frozen, one call per env step."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from sb3_ext.extractors import FrozenEncoderExtractor, extractor_kwargs
from sb3_ext.map_to_latent import MapEncoderLike, MapToLatent, freeze
from sb3_ext.policies import ThesisPolicy
from sb3_ext.representations import DownsampledMap
from sb3_ext.vec_env import MapfVecEnv, make_mapf_vec_env
from wm_encoder.config import ModelConfig
from wm_encoder.export import ENCODER_FORMAT, ENCODER_VERSION, FrozenEncoder, load_encoder
from wm_encoder.model import MapEncoder

D = 14
SMALL = ModelConfig(channels=(4, 8, 8, 8), hidden_dim=16, latent_dim=8)
ENCODED: list[int] = []  # batch sizes of CountingMap.encode calls, shared by every copy


class CountingMap(DownsampledMap):
    """DownsampledMap that records every encode call in the module-level ENCODED list."""

    def encode(self, maps: np.ndarray) -> np.ndarray:
        ENCODED.append(len(maps))
        return super().encode(maps)


def _encoder_file(path: Path, config: ModelConfig = SMALL) -> Path:
    th.manual_seed(0)
    state = {k: v.clone() for k, v in MapEncoder(config).state_dict().items()}
    th.save({"format": ENCODER_FORMAT, "version": ENCODER_VERSION,
             "model_config": config.to_dict(), "state_dict": state, "data_summary": {},
             "train_summary": {"step": 0, "val_loss": None, "train_loss": None}}, path)
    return path


def _ppo(venv: MapfVecEnv, map_to_h: MapToLatent, n_steps: int, n_epochs: int = 2) -> PPO:
    kwargs = dict(obs_dim=venv.obs_dim, context_dim=venv.context_dim, **extractor_kwargs(map_to_h))
    return PPO(ThesisPolicy, venv, n_steps=n_steps, batch_size=n_steps * venv.num_envs // 2,
               n_epochs=n_epochs, gamma=0.9, gae_lambda=0.9, ent_coef=1e-4, seed=0,
               policy_kwargs=kwargs, device="cpu")


def _scene_wrappers(venv: MapfVecEnv) -> list:
    """The in-process LayoutWrapper of every scene (SuperSuit copies the env per scene)."""
    return [markov.par_env for markov in venv.venv.venv.vec_envs]


def test_extractor_is_identity_without_parameters() -> None:
    map_to_h = MapToLatent(DownsampledMap(cells=2))
    space = spaces.Box(-np.inf, np.inf, (D + 12,), np.float32)
    extractor = FrozenEncoderExtractor(space, map_to_h)
    assert extractor.features_dim == D + 12 and list(extractor.parameters()) == []
    x = th.randn(5, D + 12)
    assert th.equal(extractor(x), x)
    assert extractor.map_to_h is map_to_h and extractor.latent_dim == 12
    maps = np.random.default_rng(0).integers(0, 256, (3, 64, 64, 3), dtype=np.uint8)
    np.testing.assert_array_equal(extractor.encode_maps(maps), DownsampledMap(2).encode(maps))
    assert map_to_h.n_calls == 1 and map_to_h.n_maps == 3
    assert MapToLatent.of(map_to_h) is map_to_h and MapToLatent.of(extractor) is map_to_h
    assert isinstance(map_to_h, MapEncoderLike)
    with pytest.raises(ValueError, match="holds no encoder"):
        FrozenEncoderExtractor(space).encode_maps(maps)
    with pytest.raises(ValueError, match=r"uint8 of shape \(B, 64, 64, 3\)"):
        map_to_h.encode_maps(maps[0])
    with pytest.raises(ValueError, match="lacks"):
        MapToLatent(object())  # type: ignore[arg-type]


def test_map_to_latent_freezes_a_plain_module_and_restores_flush_denormal() -> None:
    module = FrozenEncoder(MapEncoder(SMALL))
    encoder = module.encoder.train()  # a plain MapEncoder in train mode, with gradients
    for p in encoder.parameters():
        p.requires_grad_(True)
    encoder.latent_dim, encoder.map_size = SMALL.latent_dim, SMALL.map_size
    encoder.encode = module.encode
    map_to_h = MapToLatent(encoder)
    assert not encoder.training and not any(p.requires_grad for p in encoder.parameters())
    assert freeze(th.nn.Linear(2, 2)).training is False
    h = map_to_h.encode_maps(np.zeros((2, 64, 64, 3), np.uint8))
    assert h.shape == (2, 8) and h.dtype == np.float32
    tiny = th.tensor([1e-40])  # a float32 denormal survives: the flag was switched back off
    assert (tiny * 1.0).item() != 0.0


def test_encoder_stays_bit_identical_and_frozen_under_ppo(tmp_path: Path) -> None:
    path = _encoder_file(tmp_path / "encoder.pt")
    saved = th.load(path, weights_only=True)["state_dict"]
    map_to_h = MapToLatent(load_encoder(path))
    venv = make_mapf_vec_env("wm-mappo", 4, 2, encoder=map_to_h, env_options={"max_cycles": 30})
    model = _ppo(venv, map_to_h, n_steps=64, n_epochs=3)
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(total_timesteps=2 * 64 * venv.num_envs)  # two rollouts + updates
    policy = model.policy
    assert any(not th.equal(before[k], v) for k, v in policy.state_dict().items())  # it learned
    assert policy.features_extractor.map_to_h is map_to_h
    encoders = [map_to_h.encoder] + [w.map_to_h.encoder for w in _scene_wrappers(venv)]
    assert len({id(e) for e in encoders}) == 3  # the policy's and one copy per scene
    for encoder in encoders:
        state = encoder.encoder.state_dict()
        assert state.keys() == saved.keys()
        for name, value in saved.items():  # bit for bit, ortho_init and 2 updates later
            assert th.equal(state[name], value), name
        assert not any(m.training for m in encoder.modules())
        assert not any(p.requires_grad for p in encoder.parameters())
    # the encoder is outside the policy's module tree, optimizer and state_dict
    assert not any(m is map_to_h.encoder for m in policy.modules())
    ids = {id(p) for p in map_to_h.encoder.parameters()}
    optimized = {id(p) for group in policy.optimizer.param_groups for p in group["params"]}
    assert not ids & {id(p) for p in policy.parameters()} and not ids & optimized
    assert not any("encoder" in k for k in policy.state_dict())
    assert sum(w.map_to_h.n_calls for w in _scene_wrappers(venv)) > 0
    venv.close()


class _EpisodeEnds(BaseCallback):
    """Counts scene episode ends (agent 0 of each scene done) during rollouts."""

    def __init__(self, n_agents: int) -> None:
        super().__init__()
        self.n_agents, self.ends = n_agents, 0

    def _on_step(self) -> bool:
        self.ends += int(np.sum(self.locals["dones"][:: self.n_agents]))
        return True


@pytest.mark.parametrize(("n_agents", "n_envs", "n_steps", "n_epochs"),
                         [(2, 1, 40, 1), (5, 2, 40, 4), (3, 3, 24, 2)])
def test_one_encoder_call_per_env_step(n_agents: int, n_envs: int, n_steps: int,
                                       n_epochs: int) -> None:
    ENCODED.clear()
    map_to_h = MapToLatent(CountingMap(cells=2))
    venv = make_mapf_vec_env("wm-mappo", n_agents, n_envs, encoder=map_to_h,
                             env_options={"max_cycles": 15})
    model = _ppo(venv, map_to_h, n_steps=n_steps, n_epochs=n_epochs)
    ends = _EpisodeEnds(n_agents)
    model.learn(total_timesteps=n_steps * venv.num_envs, callback=ends)  # one rollout + update
    assert ends.ends > 0  # auto-resets happened
    # one call per vec-env step (and the first reset) for the maps of all scenes: per scene
    # first reset + one per step + one terminal map per auto-reset, encoded exactly once
    assert len(ENCODED) == 1 + n_steps
    assert all(batch >= n_envs for batch in ENCODED)
    assert sum(ENCODED) == n_envs * (1 + n_steps) + ends.ends
    assert map_to_h.n_calls == 0  # the policy's own copy never encodes in PPO's epochs
    assert sum(w.map_to_h.n_calls for w in _scene_wrappers(venv)) == len(ENCODED)
    venv.close()


def test_downsampled_map_plugs_into_the_same_agent() -> None:
    map_to_h = MapToLatent(DownsampledMap(cells=4))
    venv = make_mapf_vec_env("wm-mappo", 3, 2, encoder=map_to_h, env_options={"max_cycles": 20})
    assert venv.context_dim == 48 and venv.observation_space.shape == (D + 48,)
    model = _ppo(venv, map_to_h, n_steps=32)
    before = [p.clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=32 * venv.num_envs)
    assert any(not th.equal(a, b) for a, b in zip(before, model.policy.parameters(),
                                                  strict=True))
    assert model.policy.mlp_extractor.actor.in_dim == D + 48
    actions, _ = model.predict(venv.reset(), deterministic=True)
    assert actions.shape == (6, 2) and np.all(np.abs(actions) <= 1.0)
    venv.close()


def test_saved_model_keeps_its_encoder(tmp_path: Path) -> None:
    map_to_h = MapToLatent(load_encoder(_encoder_file(tmp_path / "encoder.pt")))
    venv = make_mapf_vec_env("wm-mappo", 2, 1, encoder=map_to_h, env_options={"max_cycles": 10})
    model = _ppo(venv, map_to_h, n_steps=16)
    model.save(tmp_path / "model.zip")
    loaded = PPO.load(tmp_path / "model.zip", device="cpu")
    restored = loaded.policy.features_extractor.map_to_h
    maps = np.zeros((1, 64, 64, 3), np.uint8)
    np.testing.assert_array_equal(restored.encode_maps(maps), map_to_h.encode_maps(maps))
    venv.close()


def test_map_to_latent_precision() -> None:
    from wm_encoder.export import resolve_precision

    encoder = FrozenEncoder(MapEncoder(SMALL))
    assert MapToLatent(encoder).precision == resolve_precision("auto")
    exact = MapToLatent(encoder, precision="float32")
    assert exact.precision == "float32" and exact.encoder is encoder
    fast = MapToLatent(encoder, precision="bfloat16")
    maps = np.random.default_rng(0).integers(0, 256, (3, SMALL.map_size, SMALL.map_size, 3),
                                             dtype=np.uint8)
    reference = exact.encode_maps(maps)
    np.testing.assert_allclose(fast.encode_maps(maps), reference,
                               atol=0.02 * np.abs(reference).max())
    assert MapToLatent(DownsampledMap(cells=4)).precision == "float32"
    with pytest.raises(ValueError, match="precision='bfloat16' needs an encoder with"):
        MapToLatent(DownsampledMap(cells=4), precision="bfloat16")
