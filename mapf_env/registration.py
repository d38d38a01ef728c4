"""Registry entries, made on ``import mapf_env`` (neither registry discovers plugins).

PettingZoo (>= 1.27): ``pettingzoo.make("parallel", "mapf_env/navigation-v0", **options)``
and ``pettingzoo.make("aec", "mapf_env/navigation-v0", **options)``.
Gymnasium: ``gymnasium.make("mapf_env/Navigation-v0", **options)``, the single-agent
joint view of ``mapf_env.gym_env``.
"""

from __future__ import annotations

import gymnasium
import pettingzoo

PETTINGZOO_ID = "mapf_env/navigation-v0"
GYMNASIUM_ID = "mapf_env/Navigation-v0"


def register_all() -> None:
    """Register the environments once; importing mapf_env calls this."""
    if PETTINGZOO_ID not in pettingzoo.parallel_registry:
        pettingzoo.register("parallel", PETTINGZOO_ID, "mapf_env.navigation_v0:parallel_env")
        pettingzoo.register("aec", PETTINGZOO_ID, "mapf_env.navigation_v0:env")
    if GYMNASIUM_ID not in gymnasium.registry:
        gymnasium.register(GYMNASIUM_ID, entry_point="mapf_env.gym_env:NavigationGymEnv")
