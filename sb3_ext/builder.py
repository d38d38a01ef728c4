"""The one place that builds a model from a `PPOConfig`: encoder, map → h, policy, PPO.

Training (`sb3_ext.training.train`), loading (`sb3_ext.loading.load_actor`) and the benchmarks
build through these functions, so a model is built from a config in one way:

- `load_run_encoder`: the frozen encoder of a world-model config, its map size checked;
- `run_map_to_latent`: the run's "map → h" with its h (and f) normalization, fitted or stored;
- `policy_kwargs`: the `sb3_ext.policies.ThesisPolicy` arguments on a layout;
- `ppo_kwargs`: the `sb3_ext.normalizing_ppo.NormalizingPPO` arguments;
- `build_ppo`: the PPO object of a config on its env, as a fresh run builds it;
- `build_policy`: the untrained policy of a stored run (for loading its weights).

The run folder's format (what is stored, and how it is read back) is `sb3_ext.runs`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces

from sb3_ext.algos import uses_world_model
from sb3_ext.config import PPOConfig
from sb3_ext.extractors import extractor_kwargs
from sb3_ext.latent_normalization import (
    LatentNormalization,
    fit_latent_normalization,
    fit_spatial_normalization,
)
from sb3_ext.map_to_latent import MapToLatent
from sb3_ext.normalizing_ppo import GatherRolloutBuffer, NormalizingPPO
from sb3_ext.policies import ThesisPolicy
from sb3_ext.runs import StoredLayout
from wm_encoder.export import FrozenEncoder, load_encoder

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env import VecEnv

    from sb3_ext.vec_env import MapfVecEnv

ACTION_SPACE = spaces.Box(-1.0, 1.0, (2,), np.float32)  # mapf_env's per-agent action space


def load_run_encoder(config: PPOConfig) -> FrozenEncoder | None:
    """The frozen encoder of a "wm-mappo" / "wm-local" config (None otherwise), map size checked.

    It computes in the config's ``encoder_precision`` ("auto" resolved on this machine).

    Raises ValueError when the file is not a valid encoder (`wm_encoder.export.load_encoder`)
    or when its ``map_size`` differs from the env's ``map_resolution``.
    """
    if not uses_world_model(config.algo):
        return None
    encoder = load_encoder(config.encoder_path)
    resolution = config.navigation.map_resolution
    if encoder.map_size != resolution:
        raise ValueError(f"encoder {config.encoder_path} has map_size={encoder.map_size} but "
                         f"the env's map_resolution={resolution}; set env_options"
                         f"['map_resolution']={encoder.map_size} or use an encoder trained "
                         f"on {resolution}x{resolution} maps")
    return encoder.with_precision(config.encoder_precision)


def run_map_to_latent(config: PPOConfig, encoder: FrozenEncoder | None,
                      stored: dict[str, Any] | None = None) -> MapToLatent | None:
    """The run's "map → h" (None without an encoder): `encoder` at its precision.

    It comes with an h normalization. `stored` is config.json's "encoder" block of an existing run
    (resumed or evaluated): its normalization is used as stored (none in it: raw h, as in runs
    from before ``normalize_h``). Without `stored`, ``normalize_h`` fits one on the training env
    (`sb3_ext.latent_normalization.fit_latent_normalization`, seeded with ``config.seed``; on
    every count of a mixed crowd). A "wm-local" run gets the normalization of its local vector f
    beside it the same way (``spatial_normalization``;
    `sb3_ext.latent_normalization.fit_spatial_normalization`).
    """
    if encoder is None:
        return None
    raw = MapToLatent(encoder, precision=encoder.precision)
    local = config.algo == "wm-local"
    if stored is not None:
        normalization = _stored_normalization(stored, "h_normalization")
        spatial = _stored_normalization(stored, "spatial_normalization") if local else None
    elif config.normalize_h:
        normalization = fit_latent_normalization(raw, config.agent_counts, config.env_options,
                                                 seed=config.seed)
        spatial = fit_spatial_normalization(raw, config.agent_counts, config.env_options,
                                            seed=config.seed) if local else None
    else:
        return raw
    if normalization is None and spatial is None:
        return raw
    return MapToLatent(encoder, precision=encoder.precision, normalization=normalization,
                       spatial_normalization=spatial)


def _stored_normalization(stored: dict[str, Any], key: str) -> LatentNormalization | None:
    """The normalization config.json's "encoder" block holds under `key` (None: none)."""
    return LatentNormalization.from_dict(stored[key]) if stored.get(key) else None


def policy_kwargs(config: PPOConfig, venv: MapfVecEnv,
                  map_to_h: MapToLatent | None = None) -> dict[str, Any]:
    """The `ThesisPolicy` arguments of `config`'s variant on `venv`'s layout.

    They hold the actor/critic slices, dim(h), the trunk width and whether the value layer
    carries MAPPO's ValueNorm (``value_norm``): this is the one place a policy's architecture
    is decided.

    `venv` is the `sb3_ext.vec_env.MapfVecEnv` (or anything with its ``obs_dim``,
    ``context_dim``, ``spatial_dim`` and ``slices``, as a stored layout). For "wm-local" the
    trunk's "obs" part is ``[local | f]`` (``obs_dim + spatial_dim``; `sb3_ext.observations`)
    and its context h. ``f_projection`` / ``h_projection`` add the trunks' learned
    projections of f / h (``spatial_projection`` / ``context_projection``); left None, the
    kwargs are exactly those of runs from before the options existed. With `map_to_h` the features
    extractor is a `sb3_ext.extractors.FrozenEncoderExtractor` holding it (the actor-only
    evaluation path); training leaves SB3's parameter-free flatten extractor, because its env
    already wrote h into the observations, and both give the same state dict.
    """
    kwargs: dict[str, Any] = {"obs_dim": venv.obs_dim + getattr(venv, "spatial_dim", 0),
                              "context_dim": venv.context_dim,
                              "width": config.width, "log_std_init": config.log_std_init,
                              "value_norm": config.value_norm}
    if config.algo == "mappo":
        kwargs["critic_slice"] = venv.slices["critic"]
    kwargs.update(_projection_kwargs(config, getattr(venv, "spatial_dim", 0)))
    if map_to_h is not None:
        kwargs.update(extractor_kwargs(map_to_h))
    return kwargs


def _projection_kwargs(config: PPOConfig, spatial_dim: int) -> dict[str, Any]:
    """The `ThesisPolicy` kwargs of ``f_projection`` and ``h_projection`` (none when None).

    ValueError naming f_projection when it exceeds `spatial_dim`, the size of the encoder's f.
    """
    kwargs: dict[str, Any] = {}
    if config.f_projection is not None:
        if config.f_projection > spatial_dim:
            raise ValueError(f"f_projection={config.f_projection} is out of range; allowed "
                             f"[1, {spatial_dim}] (the encoder's spatial_dim, the size of f)")
        kwargs.update(spatial_dim=spatial_dim, spatial_projection=config.f_projection)
    if config.h_projection is not None:
        kwargs["context_projection"] = config.h_projection
    return kwargs


def ppo_kwargs(config: PPOConfig) -> dict[str, Any]:
    """The `sb3_ext.normalizing_ppo.NormalizingPPO` arguments of `config`.

    They are SB3's PPO arguments (Table 5.1 values, batch size, rate) plus
    ``advantage_normalization``, and select `sb3_ext.normalizing_ppo.GatherRolloutBuffer` as the
    rollout buffer (same samples, fewer copies).
    """
    return {"rollout_buffer_class": GatherRolloutBuffer,
            "advantage_normalization": config.advantage_normalization,
            "n_steps": config.n_steps, "batch_size": config.batch_size,
            "n_epochs": config.n_epochs, "gamma": config.gamma,
            "gae_lambda": config.gae_lambda, "clip_range": config.clip_range,
            "clip_range_vf": config.clip_range_vf, "ent_coef": config.ent_coef,
            "vf_coef": config.vf_coef, "max_grad_norm": config.max_grad_norm,
            "learning_rate": config.learning_rate}


def build_ppo(config: PPOConfig, env: VecEnv, venv: MapfVecEnv, **sb3: Any) -> NormalizingPPO:
    """The PPO object of `config` on `env` (`venv`: the `MapfVecEnv` inside it), untrained.

    `ThesisPolicy` with `policy_kwargs` on `venv`'s layout, `ppo_kwargs`, the config's seed
    and device; `sb3` are further SB3 arguments (``tensorboard_log``, ``verbose``). Training
    builds every run this way, fresh or resumed (a resumed run then gets its zip's state).
    """
    return NormalizingPPO(ThesisPolicy, env, **ppo_kwargs(config),
                          policy_kwargs=policy_kwargs(config, venv), seed=config.seed,
                          device=config.device, **sb3)


def build_policy(config: PPOConfig, layout: StoredLayout,
                 map_to_h: MapToLatent | None = None) -> ThesisPolicy:
    """An untrained `ThesisPolicy` of a run's architecture (`policy_kwargs`) on its stored layout.

    For "wm-mappo" and "wm-local" its extractor is a `FrozenEncoderExtractor` holding
    `map_to_h`; it has no parameters, like the ``FlattenExtractor`` training uses, so the
    state dicts agree.
    """
    kwargs = policy_kwargs(config, layout, map_to_h)  # type: ignore[arg-type]  # a stored layout
    space = spaces.Box(-np.inf, np.inf, (layout.observation_size,), np.float32)
    learning_rate = config.learning_rate
    return ThesisPolicy(space, ACTION_SPACE, lambda _: learning_rate, use_sde=False, **kwargs)
