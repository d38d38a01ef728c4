"""sb3_ext: the thesis' PPO agents on Stable-Baselines3 (IPPO, MAPPO, WM-MAPPO).

Extends SB3 through its documented hooks only: a Tanh-Normal action distribution
(:mod:`sb3_ext.distributions`), the Fig 5.2 actor/critic trunks as an ``mlp_extractor``
(:mod:`sb3_ext.networks`) and the policy wiring them together (:mod:`sb3_ext.policies`).
"""

from sb3_ext.distributions import LOG_STD_MAX, LOG_STD_MIN, TanhNormal
from sb3_ext.networks import ThesisExtractor, ThesisTrunk
from sb3_ext.policies import ThesisPolicy

__all__ = [
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "TanhNormal",
    "ThesisExtractor",
    "ThesisPolicy",
    "ThesisTrunk",
]
