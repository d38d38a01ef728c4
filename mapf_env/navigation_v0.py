"""PettingZoo entry points of the navigation task, version 0.

``parallel_env(**options)`` is the native ParallelEnv; ``env(**options)`` is its AEC view:
PettingZoo's ``parallel_to_aec`` conversion (order enforcing included) with each action
validated before it is buffered (`NavigationAECEnv`). ``raw_env(**options)`` is that AEC env
without PettingZoo's order-enforcing wrapper, as ``raw_env`` is in PettingZoo's own envs.
Options are the fields of ``mapf_env.config.NavigationConfig`` plus ``render_mode``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo import AECEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from mapf_env.navigation import NavigationEnv


class NavigationAECEnv(parallel_to_aec_wrapper):
    """The AEC view of `NavigationEnv`: agents act in turn, then one parallel step.

    PettingZoo's ``parallel_to_aec_wrapper`` buffers each agent's action and calls the
    parallel ``step`` when the last agent has acted. If that raises (say an earlier agent's
    action was NaN), the bad action stays buffered, so every later ``step`` raises again until
    ``reset()``. Here each action is validated before it is buffered
    (`NavigationEnv.check_action`, the same rules as the parallel ``step``): a rejected action
    raises ``ValueError`` naming the agent and changes nothing, so the same agent is still to
    act and the episode goes on with a valid action. A valid action is buffered as a float64
    copy, so changing the caller's array afterwards cannot invalidate it.
    """

    def step(self, action: Any) -> None:
        """Validate the selected agent's action, then buffer it (and step at the last agent)."""
        agent = self.agent_selection
        if not (self.terminations[agent] or self.truncations[agent]):  # dead agents: None
            self.env.check_action(agent, action)
            action = np.array(action, dtype=np.float64)
        super().step(action)


def parallel_env(**options: Any) -> NavigationEnv:
    """The navigation ParallelEnv with the given options."""
    return NavigationEnv(**options)


def raw_env(**options: Any) -> NavigationAECEnv:
    """The navigation env as an AEC env without the order-enforcing wrapper.

    This is PettingZoo's ``raw_env`` convention. ``contact_response="respawn"`` is refused:
    a respawned robot is terminated and stays in ``agents`` (a training mode of the parallel
    env, `NavigationEnv`'s "Contact response"), which an AEC env, where a terminated agent
    leaves, cannot express.
    """
    parallel = NavigationEnv(**options)
    if parallel.config.contact_response != "none":
        raise ValueError(f"contact_response={parallel.config.contact_response!r} is a training "
                         "mode of the parallel env (a terminated robot stays in agents); the "
                         "AEC env (mapf_env.env) needs contact_response='none'")
    return NavigationAECEnv(parallel)


def env(**options: Any) -> AECEnv:
    """The navigation env as a PettingZoo AEC env (agents act in turn, then one step)."""
    return OrderEnforcingWrapper(raw_env(**options))
