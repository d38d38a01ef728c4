"""sb3_ext: the thesis' PPO agents on Stable-Baselines3 (IPPO, MAPPO, WM-MAPPO).

Extends SB3 through its documented hooks only: a Tanh-Normal action distribution
(:mod:`sb3_ext.distributions`), the Fig 5.2 actor/critic trunks as an ``mlp_extractor``
(:mod:`sb3_ext.networks`) and the policy wiring them together (:mod:`sb3_ext.policies`).

The names below are imported on first use, not with the package, so that the light modules
(`sb3_ext.config`, `sb3_ext.cli`'s argument parser) work without torch: ``mapf-train --help``
does, and a missing extra is reported as one line rather than a traceback.
"""

from __future__ import annotations

import importlib
from typing import Any

_HOMES = {
    "LOG_STD_MAX": "sb3_ext.distributions",
    "LOG_STD_MIN": "sb3_ext.distributions",
    "TanhNormal": "sb3_ext.distributions",
    "ThesisExtractor": "sb3_ext.networks",
    "ThesisTrunk": "sb3_ext.networks",
    "ThesisPolicy": "sb3_ext.policies",
}

__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    """``from sb3_ext import ThesisPolicy`` and the like, imported when first asked for."""
    if name in _HOMES:
        value = getattr(importlib.import_module(_HOMES[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'sb3_ext' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_HOMES])
