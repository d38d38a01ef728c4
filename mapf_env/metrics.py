"""Episode metrics for multi-agent pathfinding, accumulated on per-robot arrays.

The vocabulary follows POGEMA (CSR, ISR, makespan, sum of costs), adapted to continuous time
where "on goal" means within `goal_radius` and a robot may leave its goal again:

| metric | definition |
|---|---|
| episode_success | 1 if all robots were on their goals at the same step (POGEMA's CSR) |
| agent_success | fraction of robots that reached their goal at least once (ISR) |
| collisions_per_agent | mean over robots of the number of steps spent in collision |
| makespan | max over robots of its cost |
| sum_of_costs | sum over robots of its cost |
| return_per_agent | mean over robots of the undiscounted episode return |
| return_<term> | the same for one reward term (progress, collision, goal, team) |
| contacts_per_agent | mean over robots of the steps at which it enters collision |

The four return_<term> add up to return_per_agent; collisions_per_agent / contacts_per_agent is
the mean length of a contact in steps.

A robot's cost is the step (1-based) at which it last arrived on its goal if it is on its goal
when the episode ends, and the episode length otherwise (it did not finish).
"""

from __future__ import annotations

import numpy as np

from mapf_env.rewards import REWARD_TERMS, RewardTerms

METRICS: tuple[str, ...] = ("episode_success", "agent_success", "collisions_per_agent",
                            "makespan", "sum_of_costs", "return_per_agent")
"""The team metrics of an episode (the module table), in reporting order: the one list that
the demo, SB3's TensorBoard callback and the experiment's tables use."""

TERM_METRICS: tuple[str, ...] = tuple(f"return_{term}" for term in REWARD_TERMS)
"""Per-term episode returns per robot (the module table)."""

DIAGNOSTIC_METRICS: tuple[str, ...] = (*TERM_METRICS, "contacts_per_agent")
"""The summary's entries beyond `METRICS`, for a training diagnosis (which reward term drives
the return, how long contacts last; `sb3_ext.diagnostics`)."""


class EpisodeTracker:
    """Accumulates one episode's per-robot statistics, one `update` per environment step."""

    def __init__(self, n_agents: int) -> None:
        self.steps = 0
        self.returns = np.zeros(n_agents)
        self.term_returns = np.zeros((len(REWARD_TERMS), n_agents))
        self.collision_steps = np.zeros(n_agents, dtype=np.int64)
        self.contacts = np.zeros(n_agents, dtype=np.int64)
        self.in_collision = np.zeros(n_agents, dtype=bool)
        self.reached = np.zeros(n_agents, dtype=bool)
        self.on_goal = np.zeros(n_agents, dtype=bool)
        self.last_arrival = np.zeros(n_agents, dtype=np.int64)
        self.all_on_goal = False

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
        self.reached |= on_goal
        self.on_goal = on_goal.copy()
        self.all_on_goal = self.all_on_goal or bool(on_goal.all())

    def costs(self) -> np.ndarray:
        """Per-robot cost: last arrival step if on goal now, else the episode length."""
        return np.where(self.on_goal, self.last_arrival, self.steps)

    def summary(self) -> dict[str, float]:
        """The team-level metrics of the episode so far (see the module table)."""
        costs = self.costs()
        return {
            "episode_success": float(self.all_on_goal),
            "agent_success": float(self.reached.mean()),
            "collisions_per_agent": float(self.collision_steps.mean()),
            "makespan": float(costs.max()),
            "sum_of_costs": float(costs.sum()),
            "return_per_agent": float(self.returns.mean()),
            "episode_length": float(self.steps),
            **{key: float(row.mean())
               for key, row in zip(TERM_METRICS, self.term_returns, strict=True)},
            "contacts_per_agent": float(self.contacts.mean()),
        }

    def agent_summaries(self) -> list[dict[str, float]]:
        """Per-robot statistics: own return, whether it reached its goal, cost, collisions."""
        costs = self.costs().tolist()
        return [
            {"return": r, "reached_goal": bool(g), "cost": float(c), "collision_steps": int(k)}
            for r, g, c, k in zip(self.returns.tolist(), self.reached.tolist(), costs,
                                  self.collision_steps.tolist(), strict=True)
        ]
