"""mapf-env: continuous multi-agent pathfinding for reinforcement learning.

>>> import mapf_env
>>> env = mapf_env.parallel_env(n_agents=4, max_cycles=16)
>>> observations, infos = env.reset(seed=0)
>>> observations["agent_0"].shape
(14,)
>>> env.state().shape
(64, 64, 3)

The submodules `mapf_env.rollout` (whole episodes with a batch policy) and `mapf_env.video`
(mp4/gif writing, which loads OpenCV) are attributes of the package, imported on first use.
"""

from mapf_common.lazy import lazy_attributes
from mapf_common.provenance import SOURCE_VERSION
from mapf_env.config import NavigationConfig
from mapf_env.heuristic import HeuristicController
from mapf_env.navigation import NavigationEnv
from mapf_env.navigation_v0 import env, parallel_env
from mapf_env.registration import FAMILY_IDS, GYMNASIUM_ID, PETTINGZOO_ID, register_all
from mapf_env.scenarios import SCENARIOS, max_agents

register_all()

__version__ = SOURCE_VERSION

# `mapf_env.rollout` and `mapf_env.video` are imported on first access (PEP 562), which keeps
# ``import mapf_env`` light (video loads OpenCV)
__getattr__, __dir__ = lazy_attributes(__name__, submodules=("rollout", "video"))


__all__ = [
    "FAMILY_IDS",
    "GYMNASIUM_ID",
    "PETTINGZOO_ID",
    "SCENARIOS",
    "HeuristicController",
    "NavigationConfig",
    "NavigationEnv",
    "__version__",
    "env",
    "max_agents",
    "parallel_env",
    "rollout",
    "video",
]
