"""sb3_ext: the thesis' PPO agents on Stable-Baselines3 (IPPO, MAPPO, WM-MAPPO; WM-local).

Extends SB3 through its documented hooks only: a Tanh-Normal action distribution
(:mod:`sb3_ext.distributions`), the Fig 5.2 actor/critic trunks as an ``mlp_extractor``
(:mod:`sb3_ext.networks`) and the policy wiring them together (:mod:`sb3_ext.policies`).

What users call is importable from the package itself::

    from sb3_ext import PPOConfig, preset_config, train, load_actor
    train(PPOConfig(algo="ippo", n_agents=20, total_steps=1_500_000), "runs/ippo")
    actor = load_actor("runs/ippo").actor        # an ActorPolicy, for any number of robots
    # the recipe that learns at large N, on a mixed crowd of 10, 20 and 40 robots
    train(preset_config("recommended", n_agents=[10, 20, 40], n_envs=6), "runs/mix")

The names are imported on first use (PEP 562), not with the package, so that the light
modules (`sb3_ext.config`, `sb3_ext.observations`, `sb3_ext.cli`'s argument parser) work
without Stable-Baselines3 or torch: ``mapf-train --help`` does, and a missing extra is reported
as one line rather than a traceback.
"""

from __future__ import annotations

from mapf_common.lazy import lazy_attributes

_HOMES = {
    "ALGOS": "sb3_ext.algos",
    "PPOConfig": "sb3_ext.config",
    "preset_config": "sb3_ext.config",
    "PRESETS": "sb3_ext.presets",
    "TrainingDiagnostics": "sb3_ext.diagnostics",
    "make_mapf_vec_env": "sb3_ext.vec_env",
    "MapfVecEnv": "sb3_ext.vec_env",
    "LayoutWrapper": "sb3_ext.observations",
    "MapEncoderLike": "sb3_ext.map_to_latent",
    "SpatialMapEncoderLike": "sb3_ext.map_to_latent",
    "MapToLatent": "sb3_ext.map_to_latent",
    "DownsampledMap": "sb3_ext.representations",
    "ThesisPolicy": "sb3_ext.policies",
    "TanhNormal": "sb3_ext.distributions",
    "train": "sb3_ext.training",
    "load_actor": "sb3_ext.loading",
    "ActorPolicy": "sb3_ext.evaluate",
}

_DEPRECATED = {"make_vec_env": "sb3_ext.vec_env"}
"""Old names, importable for one release; calling one warns (DeprecationWarning)."""

__all__ = sorted(_HOMES)

__getattr__, __dir__ = lazy_attributes(__name__, {**_HOMES, **_DEPRECATED})
"""``from sb3_ext import train`` and the like, imported when first asked for (PEP 562)."""
