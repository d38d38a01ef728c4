"""A safety filter for any controller: its force, changed as little as possible to stay clear.

The filter sits between a controller (a trained policy, the heuristic, anything that maps
observations to actions) and the env. Each step it

1. estimates from the robot's own observations what the sensor-only ORCA estimates
   (`mapf_env.orca.sensed.LidarTracker`: its velocity from its goal vector's change and the
   action it applied, the LIDAR hits as robot-sized discs with velocities from the previous
   scan);
2. predicts the velocity the controller's action would give, ``v' = a v + b u``
   (`mapf_env.orca.dynamics`);
3. keeps it if it lies in every ORCA half-plane of the sensed hits; otherwise replaces it by
   the nearest velocity that does (`mapf_env.orca.program`), and sends the action reaching it.

Because ``v'`` is affine in the action with the same gain b on both axes, the nearest safe
velocity is the nearest safe action: the filter changes the force as little as possible (in
the Euclidean norm) under the ORCA constraints.

Why an ORCA projection and not a control-barrier-function QP: our robots are double
integrators with drag, for which a CBF on a disc needs a relative-degree-two construction
(and a velocity per hit, which the LIDAR does not give); ORCA's half-planes already encode
"no contact within τ" for moving neighbours in velocity space, the one-step reachable box
makes the change realizable, and the same program gives the sensor-only reference, so a
filtered policy and ORCA are measured with one notion of safety. Its defaults are the
sensor-only ORCA's (`mapf_env.orca.config.SENSOR_ORCA`).

From Python, on any PettingZoo policy::

    safety = SafetyFilter(env.config)
    safe_policy = safety.wrap(policy)       # dict of observations -> dict of actions
    observations, _ = env.reset(seed=0)
    safety.reset()                          # at every episode start
    while env.agents:
        observations, *_ = env.step(safe_policy(observations))

`mapf_experiment.controllers.FilteredBatchController` wraps a sweep's controller, and
``mapf-eval --filter`` adds the filtered row to an evaluation.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mapf_env.config import NavigationConfig
from mapf_env.orca.config import SENSOR_ORCA, OrcaConfig, params_or
from mapf_env.orca.sensed import LidarTracker
from mapf_env.orca.solver import OrcaStep, orca_actions

Policy = Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]


class SafetyFilter:
    """ORCA projection of a controller's actions from the robot's own observations.

    Args:
        config: the env's `NavigationConfig` (its observations must hold a LIDAR).
        params: ORCA's parameters; default `SENSOR_ORCA`.
    """

    def __init__(self, config: NavigationConfig, params: OrcaConfig | None = None) -> None:
        self.config = config
        self.params = params_or(params, SENSOR_ORCA)
        self.tracker = LidarTracker(config, self.params.max_neighbors)
        self.last: OrcaStep | None = None
        self.changed = np.zeros(0, bool)
        """Per robot, whether the last `filter` call changed its action."""

    def reset(self) -> None:
        """Start a new episode (robots at rest, no previous scan)."""
        self.tracker.reset()

    def filter(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(N, 2) float32 safe actions for one scene's (N, obs_dim) observations.

        `actions` are the controller's (N, 2) actions for the same observations (clipped to
        [-1, 1] first, as the env clips them).
        """
        actions = np.asarray(actions, np.float64)
        if actions.shape != (len(observations), 2) or not np.isfinite(actions).all():
            raise ValueError(f"actions must be a finite ({len(observations)}, 2) array (one "
                             f"action per observation row), got shape {actions.shape}")
        actions = np.clip(actions, -1.0, 1.0)
        own, neighbours = self.tracker.observe(observations)
        model = self.tracker.model
        preferred = model.predicted(own, actions)
        step = orca_actions(model, self.params, self.config.agent_radius, own, preferred,
                            neighbours, np.full((len(own), 0, 2), np.nan))
        self.changed = ~np.all(step.velocities == preferred, axis=1)
        safe = np.where(self.changed[:, None], step.actions, actions).astype(np.float32)
        self.last = step
        self.tracker.applied(safe)
        return safe

    def wrap(self, policy: Policy) -> Policy:
        """`policy` (observation dict -> action dict) with its actions filtered."""
        def filtered(observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
            agents = list(observations)
            raw = policy(observations)
            safe = self.filter(np.stack([observations[a] for a in agents]),
                               np.stack([np.asarray(raw[a], np.float64) for a in agents]))
            return dict(zip(agents, safe, strict=True))

        return filtered
