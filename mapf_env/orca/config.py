"""The parameters of ORCA and of the safety filter: defaults, ranges and why, in one place.

The defaults were tuned on tuning seeds only (``benchmarks/bench_orca.py --tune``: 8 episodes
at N = 20, 60 and 150 on ``open`` with episode seeds N·10⁶ + i; the sweep's evaluation seeds
start at 10⁹) and then frozen; the fields say what the tuning found, its table is in
docs/orca_tuning.md. A bad value raises ValueError naming the field
and its allowed range; `check_against` refuses values that make no sense for an env (a
neighbour distance below the robot's diameter).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from mapf_common.fields import check_fields, describe, option
from mapf_env.config import NavigationConfig


def _parameter(default: Any, doc: str, *, low: float, low_open: bool = False) -> Any:
    """An ORCA parameter (`mapf_common.fields.option`): RVO2's and our tuning in its doc."""
    return option(default, doc, "ORCA (van den Berg et al. 2011); value tuned, docs/orca_tuning.md",
                  low, low_open)


@dataclass(frozen=True)
class OrcaConfig:
    """ORCA's parameters (van den Berg et al. 2011; RVO2's names in brackets)."""

    time_horizon: float = _parameter(
        0.5, "τ [timeHorizon], seconds: velocities must stay collision-free with every "
        "neighbour for this long. Tuned over 0.5 / 1 / 2 s with the margins 0.005 / 0.01 / "
        "0.02: at margin 0.01 all three are collision-free on 99.8-100 % of robots at N = 20 "
        "and 60; at N = 150 0.5 s is best (0.960 collision-free, 0.985 arrived; 1 s: 0.943, "
        "0.988; 2 s: 0.924, 0.963, crowds freeze). Robots this agile (one step nearly stops "
        "them) need no longer look-ahead.",
        low=0.0, low_open=True)
    obstacle_time_horizon: float = _parameter(
        0.5, "τ_obstacle [timeHorizonObst], seconds, for walls and obstacles (static, so a "
        "shorter horizon suffices and lets robots pass close to walls).", low=0.0,
        low_open=True)
    margin: float = _parameter(
        0.01, "Added to the combined radius of two robots (and to a robot's radius against "
        "obstacles), world units: the env counts a collision when surfaces are closer than "
        "collision_margin (0.005), and a robot moves with its average, not its end-of-step, "
        "velocity within a step. Tuned: 0.005 leaves 10 % of the robots with a contact at "
        "N = 60, 0.02 loses arrivals at N = 150 (0.92 instead of 0.99 at τ = 0.5).", low=0.0)
    max_neighbors: int = _parameter(
        8, "K [maxNeighbors]: the nearest robots (or LIDAR hits) that get a half-plane.",
        low=1)
    neighbor_distance: float = _parameter(
        0.4, "[neighborDist], world units: robots farther than this get no half-plane "
        "(privileged ORCA; the sensor-only variant sees only its LIDAR range).", low=0.0,
        low_open=True)
    obstacle_slots: int = _parameter(
        4, "The nearest walls / obstacles (within obstacle_distance) that get a half-plane.",
        low=0)
    obstacle_distance: float = _parameter(
        0.2, "Walls and obstacles farther than this (surface distance) get no half-plane.",
        low=0.0, low_open=True)
    max_speed: float | None = _parameter(
        None, "[maxSpeed], world units per second, of the preferred velocity; None: the "
        "terminal speed of a full action along an axis (0.187 at the default physics), the "
        "speed every direction can hold.", low=0.0, low_open=True)
    goal_time: float = _parameter(
        0.5, "Near the goal the preferred speed is distance / goal_time (seconds), so a "
        "robot slows down instead of overshooting.", low=0.0, low_open=True)
    keep_right: float = _parameter(
        0.05, "Radians the preferred velocity is turned clockwise: perfectly symmetric "
        "encounters (two robots exactly head-on) otherwise stall, both slowing to a stop "
        "face to face (RVO2's examples perturb the preferred velocity at random for this; "
        "a fixed turn keeps ORCA deterministic and makes every robot pass on the same side; "
        "it lengthens a free path by 1 / cos(0.05) - 1 = 0.1 %).", low=0.0)
    responsibility: float = _parameter(
        0.5, "The share of each avoidance a robot takes (ORCA: 0.5, both robots do half).",
        low=0.0, low_open=True)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.responsibility > 1.0:
            raise ValueError(f"responsibility={self.responsibility!r} is out of range; "
                             "allowed (0, 1]")

    def check_against(self, config: NavigationConfig) -> None:
        """ValueError if the parameters cannot work in an env of `config`."""
        diameter = 2.0 * config.agent_radius
        if self.neighbor_distance < diameter:
            raise ValueError(f"neighbor_distance={self.neighbor_distance!r} is below the "
                             f"robots' diameter {diameter:g}: no neighbour could ever be "
                             f"seen before contact; allowed [{diameter:g}, inf)")

    def describe(self) -> dict[str, dict[str, Any]]:
        """Each parameter's value, description and source (`mapf_common.fields.describe`)."""
        return describe(self)


def params_or(params: OrcaConfig | None, default: OrcaConfig) -> OrcaConfig:
    """`params`, or `default` when None; ValueError for anything but an `OrcaConfig`."""
    if params is None:
        return default
    if not isinstance(params, OrcaConfig):
        raise ValueError(f"params must be an OrcaConfig, got {type(params).__name__}")
    return params


PRIVILEGED_ORCA = OrcaConfig()
"""The privileged controller's parameters: the defaults."""

SENSOR_ORCA = OrcaConfig(time_horizon=1.0, margin=0.05, responsibility=1.0)
"""The sensor-only controller's and the safety filter's parameters. A LIDAR of 12 rays sees
a neighbour as one or two surface points and its velocity only as the change of those points
over one step, so the estimated disc is often off by up to a radius: a margin of 0.05 (one
radius and a quarter more) covers that, and full responsibility (1.0 instead of ORCA's 0.5)
because a robot cannot tell a robot that avoids it from one that does not. Tuned over margins
0.01-0.07, responsibility 0.5 / 1 and τ 0.5 / 1 / 2 s (benchmarks/bench_orca.py --tune):
collision-free agent success 0.96 / 0.85 / 0.41 at N = 20 / 60 / 150, against 0.74 / 0.31 /
0.13 with the privileged margin 0.01; a margin of 0.07 keeps robots so far apart that fewer
arrive (0.92 / 0.71 / 0.27); τ = 0.5 s and 2 s sum to 0.02 and 0.08 less over the three N."""
