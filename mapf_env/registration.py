"""Registry entries, made on ``import mapf_env`` (neither registry discovers plugins).

PettingZoo (>= 1.27): ``pettingzoo.make("parallel", "mapf_env/navigation-v0", **options)``
and ``pettingzoo.make("aec", "mapf_env/navigation-v0", **options)``.
Gymnasium: ``gymnasium.make("mapf_env/Navigation-v0", **options)``, the single-agent
joint view of ``mapf_env.gym_env``.

Every scenario family (`mapf_env.scenarios.SCENARIOS`) has its own ids, the same env with
``scenario=<family>`` as a default option: ``mapf_env/navigation-<family>-v0`` (PettingZoo,
both views) and ``mapf_env/Navigation-<family>-v0`` (Gymnasium), e.g.
``pettingzoo.make("parallel", "mapf_env/navigation-bottleneck-v0", n_agents=20)``. The plain
ids are the ``open`` family (``navigation-open-v0`` is the same env).
"""

from __future__ import annotations

import gymnasium
import pettingzoo

from mapf_env.scenarios import SCENARIOS

PETTINGZOO_ID = "mapf_env/navigation-v0"
GYMNASIUM_ID = "mapf_env/Navigation-v0"
FAMILY_IDS = {name: (f"mapf_env/navigation-{name}-v0", f"mapf_env/Navigation-{name}-v0")
              for name in SCENARIOS}
"""Per scenario family, its (PettingZoo id, Gymnasium id)."""


def register_all() -> None:
    """Register the environments once; importing mapf_env calls this."""
    entries = [(PETTINGZOO_ID, GYMNASIUM_ID, {})] + [
        (pz_id, gym_id, {"scenario": name}) for name, (pz_id, gym_id) in FAMILY_IDS.items()]
    for pz_id, gym_id, kwargs in entries:
        if pz_id not in pettingzoo.parallel_registry:
            pettingzoo.register("parallel", pz_id, "mapf_env.navigation_v0:parallel_env",
                                kwargs=kwargs)
            pettingzoo.register("aec", pz_id, "mapf_env.navigation_v0:env", kwargs=kwargs)
        if gym_id not in gymnasium.registry:
            gymnasium.register(gym_id, entry_point="mapf_env.gym_env:NavigationGymEnv",
                               kwargs=kwargs)
