"""PettingZoo entry points of the navigation task, version 0.

``parallel_env(**options)`` is the native ParallelEnv; ``env(**options)`` is its AEC view
through PettingZoo's ``parallel_to_aec`` conversion (order enforcing included). ``raw_env``
is the class itself. Options are the fields of ``mapf_env.config.NavigationConfig`` plus
``render_mode``.
"""

from __future__ import annotations

from typing import Any

from pettingzoo import AECEnv
from pettingzoo.utils.conversions import parallel_to_aec

from mapf_env.navigation import NavigationEnv

raw_env = NavigationEnv


def parallel_env(**options: Any) -> NavigationEnv:
    """The navigation ParallelEnv with the given options."""
    return NavigationEnv(**options)


def env(**options: Any) -> AECEnv:
    """The navigation env as a PettingZoo AEC env (agents act in turn, then one step)."""
    return parallel_to_aec(NavigationEnv(**options))
