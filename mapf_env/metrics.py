"""Episode metrics for multi-agent pathfinding, accumulated on per-robot arrays.

The vocabulary follows POGEMA (CSR, ISR, makespan, sum of costs), adapted to continuous time
where "on goal" means within `goal_radius` and a robot may leave its goal again:

| metric | definition |
|---|---|
| episode_success | 1 if all robots were on their goals at the same step (POGEMA's CSR) |
| episode_success_collision_free | 1 if so with no robot in collision up to that step (below) |
| agent_success | fraction of robots that reached their goal at least once (ISR) |
| agent_success_collision_free | fraction that reached it, never in collision until then (below) |
| safe_rate | fraction of robots never in collision in the whole episode (GCBF+'s safe rate) |
| finish_rate | fraction of robots on their goal when the episode ends (GCBF+'s finish rate) |
| extra_time | mean over robots of the seconds to first arrival beyond the shortest time (below) |
| collisions_per_agent | mean over robots of the number of steps spent in collision |
| collision_rate | steps in collision summed over robots / (N x episode length), in [0, 1] |
| makespan | max over robots of its cost |
| sum_of_costs | sum over robots of its cost |
| return_per_agent | mean over robots of the undiscounted episode return |
| return_<term> | the same for one reward term (progress, collision, goal, team) |
| contacts_per_agent | mean over robots of the steps at which it enters collision |
| respawns_per_agent | mean over robots of the attempts a contact ended and restarted (below) |

The four return_<term> add up to return_per_agent; collisions_per_agent / contacts_per_agent is
the mean length of a contact in steps.

**Collision-aware success.** Elastic contacts cost reward but never stop a robot, so a policy
can reach every goal by pushing through the crowd; grid MAPF counts such a plan as invalid.
"In collision" is the env's flag: another robot's surface closer than ``collision_margin`` at
the end of a step (the flag that the collision reward and `collisions_per_agent` count; a bounce
that begins and ends within one step's substeps is not seen, by any of them).

- A robot succeeds *collision-free* when it reaches its goal and has not been in collision at
  any step from the first one up to and including its first arrival. Contacts after the
  first arrival do not count: a robot parked on its goal is often hit by others it cannot
  avoid (in grid MAPF where agents leave on arrival, POGEMA's ``on_target="finish"``, nothing
  can hit it at all). The robot that runs into it is in collision too and, unless it has
  arrived already, loses its own collision-free success. So
  ``agent_success_collision_free <= agent_success``.
- An episode succeeds collision-free when all robots are on their goals at the same step and
  no robot was in collision at any step up to that one, which ends the episode: a
  collision-free plan, as a grid MAPF solution must be. Then every robot also succeeded
  collision-free, so ``episode_success_collision_free = 1`` implies
  ``agent_success_collision_free = 1``.
- ``collision_rate`` = collisions_per_agent / episode_length: the probability that a
  robot-step is spent in collision, comparable across episode lengths and crowd sizes.

**Extra time** (CrowdNav's "extra time to goal", per robot): the time of its first arrival,
``step * dt``, less the shortest time it could have taken: the distance it must drive (the
straight distance less ``goal_radius``, or in a layout with obstacles the free-space
shortest path, `mapf_env.geodesic`) at the top speed of a robot, the terminal speed of a full
force on both axes (``sqrt(2) * b / (1 - a)`` of `mapf_env.orca.dynamics`: 0.264 units/s at
the default physics, no robot is ever faster). A robot that never arrived counts the
episode's duration instead (as its cost counts the episode length). The free-space path is
measured on the grid (8-connected moves: up to 1/cos(22.5°), 8.2 %, longer than the true
path), so each robot's value is clipped at 0. In seconds; 0 means "as fast as physics allows".

**Attempts** (env option ``contact_response="respawn"``, a training mode). A contact ends a
robot's attempt and `EpisodeTracker.restart` starts a new one at a new start with a new goal,
within the same episode. The arrival statistics are then those of the robot's current attempt:
reached (the goal reward is paid once per attempt), its first and last arrival, on goal, cost
and extra time (measured from the attempt's start against its own shortest time); the returns,
steps in collision, contacts and ``safe`` count the whole episode, all attempts together, and
``respawns_per_agent`` counts the restarts (0 without respawn). Since every contact ends an
attempt, a current attempt has never been in collision before its arrival, so there
``agent_success_collision_free`` equals ``agent_success`` and ``safe_rate`` is the fraction of
robots that never respawned (nor collided at the last step).

A robot's cost is the step (1-based) at which it last arrived on its goal if it is on its goal
when the episode ends, and the episode length otherwise (it did not finish).

**In the infos.** Every agent's info holds the same keys from ``reset`` to the last step (so
that TorchRL, which builds its info spec from the reset infos, and RLlib see them): the team
metrics as ``"metric_<name>"`` (`INFO_KEYS`) and the agent's own as ``"agent_<name>"``
(`AGENT_INFO_KEYS`), all floats, and the flag ``"episode_over"``. Until the step that ends
the episode the flag is False and every metric entry 0.0 (`PENDING`; not NaN, which would make
equal infos compare unequal in Gymnasium's and PettingZoo's determinism checks).
`episode_metrics` and `own_metrics` read them back as plain dicts (None before the end).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from mapf_env.rewards import REWARD_TERMS, RewardTerms

METRICS: tuple[str, ...] = ("episode_success", "episode_success_collision_free",
                            "agent_success", "agent_success_collision_free", "safe_rate",
                            "finish_rate", "extra_time", "collisions_per_agent",
                            "collision_rate", "makespan", "sum_of_costs", "return_per_agent")
"""The team metrics of an episode (the module table), in reporting order: the one list that
the demo, SB3's TensorBoard callback and the experiment's tables use."""

TERM_METRICS: tuple[str, ...] = tuple(f"return_{term}" for term in REWARD_TERMS)
"""Per-term episode returns per robot (the module table)."""

DIAGNOSTIC_METRICS: tuple[str, ...] = (*TERM_METRICS, "contacts_per_agent", "respawns_per_agent")
"""The summary's entries beyond `METRICS`, for a training diagnosis (which reward term drives
the return, how long contacts last; `sb3_ext.diagnostics`)."""


SUMMARY_METRICS: tuple[str, ...] = (*METRICS, "episode_length", *DIAGNOSTIC_METRICS)
"""Every entry of `EpisodeTracker.summary`, in its order."""

AGENT_METRICS: tuple[str, ...] = ("return", "reached_goal", "reached_goal_collision_free",
                                  "cost", "collision_steps", "safe", "finished", "extra_time")
"""Every entry of `EpisodeTracker.agent_summaries` (a robot's own statistics)."""

INFO_KEYS: dict[str, str] = {name: f"metric_{name}" for name in SUMMARY_METRICS}
"""Team metric name → its key in every agent's info."""

AGENT_INFO_KEYS: dict[str, str] = {name: f"agent_{name}" for name in AGENT_METRICS}
"""Own metric name → its key in the agent's info."""

EPISODE_OVER = "episode_over"
"""The info flag that says the metric entries hold the episode's values (its last step)."""

PENDING: dict[str, Any] = {EPISODE_OVER: False,
                           **dict.fromkeys([*INFO_KEYS.values(), *AGENT_INFO_KEYS.values()], 0.0)}
"""The metric entries of an info before the episode's last step: not over, every metric 0."""


def episode_metrics(info: Mapping[str, Any]) -> dict[str, float] | None:
    """The team metrics in one agent's info (`INFO_KEYS`) at an episode's end; None before.

    The same for every agent of the scene; ``{"episode_success": 1.0, "makespan": 57.0, ...}``.
    """
    if not info.get(EPISODE_OVER, False):
        return None
    return {name: info[key] for name, key in INFO_KEYS.items()}


def own_metrics(info: Mapping[str, Any]) -> dict[str, float] | None:
    """The agent's own metrics in its info (`AGENT_INFO_KEYS`) at an episode's end; None before."""
    if not info.get(EPISODE_OVER, False):
        return None
    return {name: info[key] for name, key in AGENT_INFO_KEYS.items()}


class EpisodeTracker:
    """Accumulates one episode's per-robot statistics, one `update` per environment step.

    Args:
        n_agents: robots in the episode.
        dt: seconds per step (for extra_time).
        shortest_times: the per-robot shortest times of extra_time (module docstring): an
            (N,) array, or a function returning it, called once when first needed (a layout
            with obstacles computes its free-space paths only at the episode's end). None:
            zeros (extra_time is then the plain arrival time).
    """

    def __init__(self, n_agents: int, dt: float = 0.1,
                 shortest_times: np.ndarray | Callable[[], np.ndarray] | None = None) -> None:
        self.dt = dt
        self._shortest_times = shortest_times
        self._shortest_source = shortest_times
        self.attempt_start = np.zeros(n_agents, dtype=np.int64)
        """Step after which each robot's current attempt began (0: at reset)."""
        self.respawns = np.zeros(n_agents, dtype=np.int64)
        self.steps = 0
        self.returns = np.zeros(n_agents)
        self.term_returns = np.zeros((len(REWARD_TERMS), n_agents))
        self.collision_steps = np.zeros(n_agents, dtype=np.int64)
        self.contacts = np.zeros(n_agents, dtype=np.int64)
        self.in_collision = np.zeros(n_agents, dtype=bool)
        self.reached = np.zeros(n_agents, dtype=bool)
        self.reached_clean = np.zeros(n_agents, dtype=bool)
        """Reached the goal with no step in collision up to the first arrival."""
        self.on_goal = np.zeros(n_agents, dtype=bool)
        self.last_arrival = np.zeros(n_agents, dtype=np.int64)
        self.first_arrival = np.zeros(n_agents, dtype=np.int64)
        """Step (1-based) of each robot's first arrival; 0 while it has not arrived."""
        self.all_on_goal = False
        self.all_on_goal_clean = False
        """All on goal at once, with no robot in collision up to the first such step."""

    def update(self, rewards: np.ndarray, in_collision: np.ndarray, on_goal: np.ndarray,
               terms: RewardTerms | None = None) -> None:
        """Record one step's rewards, collision flags and on-goal flags.

        `terms`, the step's reward split into its terms, feeds the per-term returns (they stay
        0 without it).
        """
        self.steps += 1
        self.returns += rewards
        if terms is not None:
            for row, name in zip(self.term_returns, REWARD_TERMS, strict=True):
                row += getattr(terms, name)
        self.collision_steps += in_collision
        self.contacts += in_collision & ~self.in_collision
        self.in_collision = in_collision.copy()
        arrived = on_goal & ~self.on_goal
        self.last_arrival[arrived] = self.steps
        # collision_steps already holds this step: a contact at the arrival step counts
        clean = (self.collision_steps == 0 if not self.respawns.any() else
            self.collision_steps == self._collisions_at_start)
        self.reached_clean |= on_goal & ~self.reached & clean
        self.first_arrival[on_goal & ~self.reached] = self.steps
        self.reached |= on_goal
        self.on_goal = on_goal.copy()
        if not self.all_on_goal and on_goal.all():
            self.all_on_goal = True
            self.all_on_goal_clean = not self.collision_steps.any()

    def restart(self, robots: np.ndarray) -> None:
        """Start a new attempt for the robots of the (k,) indices `robots` after this step.

        Their arrival statistics restart (module docstring, "Attempts"); the shortest times
        are computed again when next needed (the source function reads the new starts and
        goals).
        """
        if not self.respawns.any():
            self._collisions_at_start = np.zeros_like(self.collision_steps)
        self.respawns[robots] += 1
        self._collisions_at_start[robots] = self.collision_steps[robots]
        self.attempt_start[robots] = self.steps
        self.reached[robots] = False
        self.reached_clean[robots] = False
        self.on_goal[robots] = False
        self.in_collision[robots] = False
        self.first_arrival[robots] = 0
        self.last_arrival[robots] = 0
        if callable(self._shortest_source):
            self._shortest_times = self._shortest_source

    def costs(self) -> np.ndarray:
        """Per-robot cost: last arrival step if on goal now, else the episode length."""
        return np.where(self.on_goal, self.last_arrival, self.steps)

    def extra_times(self) -> np.ndarray:
        """Per-robot extra time in seconds, >= 0 (module docstring)."""
        if callable(self._shortest_times):
            self._shortest_times = np.asarray(self._shortest_times(), np.float64)
        shortest = 0.0 if self._shortest_times is None else self._shortest_times
        taken = (np.where(self.reached, self.first_arrival, self.steps)
                 - self.attempt_start) * self.dt
        return np.maximum(taken - shortest, 0.0)

    def summary(self) -> dict[str, float]:
        """The team-level metrics of the episode so far (see the module table)."""
        costs = self.costs()
        collisions = float(self.collision_steps.mean())
        return {
            "episode_success": float(self.all_on_goal),
            "episode_success_collision_free": float(self.all_on_goal_clean),
            "agent_success": float(self.reached.mean()),
            "agent_success_collision_free": float(self.reached_clean.mean()),
            "safe_rate": float((self.collision_steps == 0).mean()),
            "finish_rate": float(self.on_goal.mean()),
            "extra_time": float(self.extra_times().mean()),
            "collisions_per_agent": collisions,
            "collision_rate": collisions / self.steps if self.steps else 0.0,
            "makespan": float(costs.max()),
            "sum_of_costs": float(costs.sum()),
            "return_per_agent": float(self.returns.mean()),
            "episode_length": float(self.steps),
            **{key: float(row.mean())
               for key, row in zip(TERM_METRICS, self.term_returns, strict=True)},
            "contacts_per_agent": float(self.contacts.mean()),
            "respawns_per_agent": float(self.respawns.mean()),
        }

    def agent_summaries(self) -> list[dict[str, float]]:
        """Per-robot statistics (`AGENT_METRICS`), as floats.

        Own return, whether it reached its goal and whether collision-free (1.0 or 0.0; see
        the module docstring), cost, steps in collision, whether it was never in collision,
        whether it is on its goal now, its extra time.
        """
        columns = (self.returns, self.reached, self.reached_clean, self.costs(),
                   self.collision_steps, self.collision_steps == 0, self.on_goal,
                   self.extra_times())
        rows = np.stack(columns, axis=1).astype(np.float64).tolist()
        return [dict(zip(AGENT_METRICS, row, strict=True)) for row in rows]

    def info_entries(self) -> list[dict[str, float]]:
        """Per robot, the metric entries of its info at the episode's end.

        ``episode_over`` True, `INFO_KEYS` with the team summary, `AGENT_INFO_KEYS` with its own.
        """
        team = {EPISODE_OVER: True,
                **{INFO_KEYS[name]: value for name, value in self.summary().items()}}
        return [{**team, **{AGENT_INFO_KEYS[name]: value for name, value in own.items()}}
                for own in self.agent_summaries()]
