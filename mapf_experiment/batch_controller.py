"""The contract of a batch controller (`Controller`): what the sweep calls, for B scenes.

`mapf_experiment.sweep` plays B scenes in lockstep and asks one `Controller` for the actions
of all of them (the protocol is described in `mapf_experiment.controllers`). Its
implementations live in two modules, `mapf_experiment.controllers` (random, heuristic,
trained actors) and `mapf_experiment.reference_controllers` (ORCA, the safety filter), which
both import this one: the contract and the checks every implementation shares stand apart
from either.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from mapf_env.navigation import NavigationEnv

H_MODES = ("real", "zeros", "shuffled")
"""How a world-model policy's h is fed: as computed, zeros, another scene's (the ablations)."""

Actions = list[np.ndarray | None]
"""One (N, 2) action array per scene of the batch, None for a finished scene."""


@runtime_checkable
class Controller(Protocol):
    """Acts for every robot of B scenes at once (see `mapf_experiment.controllers`)."""

    name: str
    needs_maps: bool  # True: act() needs the scenes' global maps

    def check_env(self, env: NavigationEnv) -> None:
        """ValueError if this controller cannot act in `env` (called before any episode)."""
        ...

    def start(self, episode_seeds: Sequence[int]) -> None:
        """A new batch of B = len(episode_seeds) episodes; scene k plays episode_seeds[k]."""
        ...

    def act(self, observations: Sequence[np.ndarray | None], maps: np.ndarray | None
            ) -> Actions:
        """One (N, 2) action array per scene (None where the observation is None)."""
        ...


def checked_name(name: str) -> str:
    """`name` if it is a non-empty str (it labels rows and video files); else ValueError."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"name must be a non-empty str, got {name!r}")
    return name


def check_batch(name: str, observations: Sequence[object], n_scenes: int) -> None:
    """RuntimeError before `start`; ValueError unless `observations` has one entry per scene."""
    if n_scenes == 0:
        raise RuntimeError(f"controller {name!r}: call start(episode_seeds) before act()")
    if len(observations) != n_scenes:
        raise ValueError(f"controller {name!r}: observations must hold one entry per scene "
                         f"of the batch ({n_scenes}), got {len(observations)}")
