"""mapf-env: continuous multi-agent pathfinding for reinforcement learning.

>>> import mapf_env
>>> env = mapf_env.parallel_env(n_agents=4, max_cycles=16)
>>> observations, infos = env.reset(seed=0)
>>> observations["agent_0"].shape
(14,)
>>> env.state().shape
(64, 64, 3)
"""

from mapf_env.config import NavigationConfig
from mapf_env.heuristic import HeuristicController
from mapf_env.navigation import NavigationEnv
from mapf_env.navigation_v0 import env, parallel_env
from mapf_env.registration import GYMNASIUM_ID, PETTINGZOO_ID, register_all

register_all()

__version__ = "0.1.0"

__all__ = [
    "GYMNASIUM_ID",
    "PETTINGZOO_ID",
    "HeuristicController",
    "NavigationConfig",
    "NavigationEnv",
    "__version__",
    "env",
    "parallel_env",
]
