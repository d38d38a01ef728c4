"""sb3_ext: the thesis' PPO agents on Stable-Baselines3 (IPPO, MAPPO, WM-MAPPO).

Extends SB3 through its documented hooks only: a Tanh-Normal action distribution
(:mod:`sb3_ext.distributions`), the Fig 5.2 actor/critic trunks as an ``mlp_extractor``
(:mod:`sb3_ext.networks`) and the policy wiring them together (:mod:`sb3_ext.policies`).

What users call is importable from the package itself::

    from sb3_ext import PPOConfig, train, load_actor
    train(PPOConfig(algo="ippo", n_agents=20, total_steps=1_500_000), "runs/ippo")
    actor = load_actor("runs/ippo")              # an ActorPolicy, for any number of robots

The names are resolved on first use (PEP 562), so importing a light module such as
`sb3_ext.config` or `sb3_ext.observations` does not load Stable-Baselines3 or torch.
"""

import importlib
from typing import Any

_PUBLIC = {
    "PPOConfig": "sb3_ext.config",
    "ALGOS": "sb3_ext.algos",
    "make_vec_env": "sb3_ext.vec_env",
    "MapfVecEnv": "sb3_ext.vec_env",
    "LayoutWrapper": "sb3_ext.observations",
    "MapEncoderLike": "sb3_ext.map_to_latent",
    "MapToLatent": "sb3_ext.map_to_latent",
    "DownsampledMap": "sb3_ext.representations",
    "ThesisPolicy": "sb3_ext.policies",
    "TanhNormal": "sb3_ext.distributions",
    "train": "sb3_ext.training",
    "load_actor": "sb3_ext.loading",
    "ActorPolicy": "sb3_ext.evaluate",
}


def __getattr__(name: str) -> Any:
    """The public names above, imported from their modules on first access."""
    if name in _PUBLIC:
        return getattr(importlib.import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'sb3_ext' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_PUBLIC])


__all__ = sorted(_PUBLIC)
