"""Every option of the navigation environment, its default, its allowed range and its source.

`NavigationConfig` is the single place where defaults live. Each field carries, beside its
default, a description, the range it accepts and where the value comes from:

- "thesis <ref>": the WM-MAPPO thesis (UVic 2024), section or table given;
- "VMAS": the navigation scenario of VMAS, the simulator the thesis used;
- "ours": our own choice, with the reason in the description.

Construction validates every field and raises `ValueError` naming the option and its allowed
range (or, for a str option, its allowed values), so a bad option never reaches the simulation.
A numpy scalar counts as the Python scalar it holds (``np.int64(20)`` is the int 20,
``np.float32(0.5)`` a float, ``np.bool_`` a bool) and is stored as that; a bool is never an
int, nor a float an int. Unknown keys are rejected by `NavigationConfig.from_options`, which is
what `mapf_env.parallel_env(**options)` calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from mapf_common.fields import check_fields, check_known_keys, describe, option
from mapf_env.scenarios import check_scenario, with_defaults

Disc = tuple[float, float, float]
Box = tuple[float, float, float, float]


@dataclass(frozen=True)
class NavigationConfig:
    """Options of `mapf_env.navigation_v0`; see each field's metadata for doc and source."""

    # --- world -------------------------------------------------------------------------
    n_agents: int = option(20, "Number of disc robots.", "thesis §5.3 (trained with 20)",
                            low=1)
    half_size: float = option(
        1.0, "The world is the square [-half_size, half_size]^2.", "thesis §3.1 ([-1,1]^2)",
        low=0.0, low_open=True)
    walls: bool = option(
        True, "Rigid boundary walls on the square's edges. Deviation: the thesis map had no "
        "walls; we keep agents inside so that the global map sees every agent.", "ours")
    disc_obstacles: tuple[Disc, ...] = option(
        (), "Static disc obstacles as (x, y, radius) in world units.", "ours")
    box_obstacles: tuple[Box, ...] = option(
        (), "Static axis-aligned box obstacles as (x_min, y_min, x_max, y_max).", "ours")
    agent_radius: float = option(0.02, "Radius of every robot.", "thesis Table 3.1",
                                  low=0.0, low_open=True)
    agent_mass: float = option(1.0, "Mass of every robot.", "VMAS", low=0.0, low_open=True)
    force_multiplier: float = option(
        1.0, "An action component of 1 applies this force (world units).", "VMAS",
        low=0.0, low_open=True)
    drag: float = option(
        0.25, "Fraction of velocity lost per 0.05 s (VMAS: 0.25 per substep of its dt=0.1 "
        "with 2 substeps), applied as pymunk's Space.damping = (1 - drag)^20 per second so "
        "that it does not change with `substeps`.", "VMAS", low=0.0, high=0.999)
    dt: float = option(0.1, "Seconds of simulated time per environment step.", "VMAS",
                        low=0.0, low_open=True)
    substeps: int = option(
        4, "Physics substeps per environment step. VMAS uses 2 with soft contacts; pymunk's "
        "discrete impulse contacts let robots overlap by up to one substep's relative motion "
        "on first contact, and 4 keep that below 0.4 radius under maximal forces with 100 "
        "robots (measured; 2 gave 1 radius).", "ours", low=1)
    elasticity: float = option(1.0, "Restitution of every contact (1 = elastic).",
                                "thesis §3.1 (elastic collisions)", low=0.0, high=1.0)
    penetration_tolerance: float = option(
        0.5, "Containment backstop: after every step a robot whose surface has entered a wall "
        "or an obstacle deeper than this many agent radii is put back to that depth, its "
        "velocity into the surface removed, so every centre stays >= (1 - this) * "
        "agent_radius inside the walls and outside every obstacle. pymunk lets robots "
        "crushed by a crowd go deeper, out of the world or through thin obstacles (a robot "
        "pushed through an obstacle within a step is put back on its side too); ordinary "
        "contacts overlap by < 0.3 radius (measured), which this leaves untouched.",
        "ours", low=0.0, high=1.0)
    spawn_separation: float | None = option(
        None, "Minimum distance between any two spawn points (agents and goals together). "
        "None means 2 * agent_radius + 0.05.", "VMAS", low=0.0, low_open=True)

    # --- scenario family (mapf_env.scenarios) -----------------------------------------
    scenario: str = option(
        "open", "Scenario family, the map of every episode: 'open' (the thesis map), 'dense' "
        "(open, n_agents defaults to its spawn capacity), 'obstacles' (random discs and boxes "
        "per episode), 'bottleneck' (a wall with doors between starts and goals), 'rooms' "
        "(3 x 3 rooms joined by doors). Generated layouts keep every goal reachable; see "
        "mapf_env.scenarios (max_agents gives each family's capacity).", "ours")
    obstacle_fraction: float = option(
        0.2, "Scenario 'obstacles': fraction of the world's area covered by the random discs "
        "and boxes redrawn every episode. Above 0.3 the obstacles start to cut the free "
        "space into pieces (the reachable area falls from 67 % of the open map's at 0.2 to "
        "29 % at 0.4, measured), so max_agents falls fast.", "ours", low=0.0,
        high=0.4)
    n_doors: int = option(1, "Scenario 'bottleneck': doors in the wall.", "ours", low=1)
    door_width: float = option(
        0.2, "Scenarios 'bottleneck' and 'rooms': width of each door (at least 3 robot "
        "diameters).", "ours", low=0.0, low_open=True)

    # --- sensing -----------------------------------------------------------------------
    n_lidar_rays: int = option(12, "LIDAR rays, evenly spaced, ray 0 along +x.",
                                "thesis §3.1", low=1)
    lidar_range: float = option(0.1, "LIDAR range from the robot's centre.", "thesis §3.1",
                                 low=0.0, low_open=True)
    lidar_noise_std: float = option(
        0.0, "Std of Gaussian noise added to each LIDAR distance (then clipped to range).",
        "ours", low=0.0)
    lidar_history: int = option(
        1, "LIDAR scans in the observation: the current one and the k - 1 before it, newest "
        "first, each n_lidar_rays long, right after the goal vector (so the current scan "
        "keeps its place 2 .. 1+R whatever k). One scan shows where the neighbours are, not "
        "where they are going; Long et al. (ICRA 2018) stack the last three. At reset the "
        "missing past scans are copies of the first one (copy-padded: a robot at rest; zeros "
        "would read as obstacles touching every ray).", "ours (Long et al. 2018: 3)", low=1,
        high=16)
    observe_velocity: bool = option(
        False, "Append the robot's own velocity (vx, vy) to its observation.", "ours")
    observe_position: bool = option(
        False, "Append the robot's own position (x, y) / half_size (in [-1, 1] with walls) "
        "as the last two values of its observation, after the velocity, so a policy knows "
        "where it is on the global map (sb3_ext's 'wm-local' reads its map features there).",
        "ours")

    observation_units: str = option(
        "world", "'world': every observation value in world units (the goal displacement, "
        "LIDAR distances, own velocity), as the thesis gives them. 'unit': each part divided "
        "by its natural scale so that it spans about [-1, 1]: the goal displacement by "
        "2 half_size, the LIDAR distances by lidar_range (1: nothing hit), the velocity by the "
        "terminal speed of a full action along an axis (0.187 at the default physics); the "
        "position is already divided by half_size. In world units a LIDAR reading moves by "
        "at most 0.1 while the goal displacement spans 4, so a freshly initialised network "
        "barely sees the LIDAR and PPO does not grow those weights within a few million "
        "steps (docs/avoidance). Controllers that read the observation "
        "(`mapf_env.observation_units.in_world_units`) undo it.", "ours",
        choices=("world", "unit"))

    # --- task --------------------------------------------------------------------------
    goal_radius: float = option(
        0.05, "A robot is on its goal when its centre is within this distance of the goal.",
        "VMAS (goal landmark radius)", low=0.0, low_open=True)
    collision_margin: float = option(
        0.005, "Two robots are in collision when their surfaces are closer than this.",
        "VMAS", low=0.0)
    on_collision: str = option(
        "none", "What a contact does to the robots in it. 'none': nothing beyond the elastic "
        "impulse and collision_reward, so a robot can push through a crowd (pymunk, as the "
        "thesis). 'stop': a hard contact, as in grid MAPF where a move into an occupied cell "
        "is cancelled: after every step each robot in collision (the flag of collision_reward:"
        " another robot's surface closer than collision_margin) loses its velocity, so it "
        "starts the next step at rest; positions are untouched (the containment guarantee "
        "holds) and the observation's velocity is then 0.",
        "ours", choices=("none", "stop"))
    contact_response: str = option(
        "none", "What a contact does to a robot's attempt (a training mode; evaluation keeps "
        "'none'). 'none': nothing, the episode goes on for every robot (the thesis). "
        "'respawn': a robot in collision (the flag of collision_reward) ends its attempt, as "
        "in Long et al. 2018's per-robot reset: it receives contact_end_reward once, its "
        "termination flag is True for that step, and it is moved to a new start with a new "
        "goal drawn by the scenario family's rules (clear of every robot, goal and obstacle), "
        "its velocity zeroed and its LIDAR history restarted, so the observation returned for "
        "it is the first one of a new attempt; the scene goes on and agents keeps all N "
        "robots (so it breaks PettingZoo's rule that a terminated agent leaves). Each robot "
        "of a colliding pair is in collision, so both respawn. At the step that ends the "
        "episode (all on goal, or max_cycles) a robot in collision is terminated and "
        "penalised but not moved. Arrival metrics then describe each robot's current "
        "attempt (see NavigationEnv). A scripted layout in reset options is refused.",
        "ours (Long et al., ICRA 2018: a collision ends that robot's episode, others go on)",
        choices=("none", "respawn"))
    contact_end_reward: float = option(
        -10.0, "contact_response='respawn': the one-time reward of a robot whose attempt a "
        "contact ends, on top of collision_reward (in the info's reward_collision). About "
        "minus the arrival reward goal_reward = +10, as Long et al. 2018 pair -15 for a "
        "collision with +15 for an arrival. Must be <= 0; unused with 'none'.",
        "ours (Long et al., ICRA 2018: -15 / +15)", high=0.0)
    near_miss_penalty: float = option(
        0.0, "Near-miss shaping: a robot pays this much (reward -near_miss_penalty) at every "
        "step where one of its LIDAR rays reads less than near_miss_distance, i.e. where it "
        "senses another robot, a wall or an obstacle that close (the noise-free reading: the "
        "LIDAR has no identities, so the term is what the robot itself can see coming). A "
        "contact reads about agent_radius, so it is a near miss too. Info key "
        "reward_near_miss. 0: off (the thesis).", "ours (JaxNav: -0.1 when a ray reads below "
        "r + 0.1; GA3C-CADRL: within 0.2 m)", low=0.0)
    near_miss_distance: float | None = option(
        None, "The LIDAR reading (from the robot's centre, world units) below which a ray is "
        "a near miss of near_miss_penalty; at most lidar_range. None: 2 * agent_radius, a "
        "surface gap of one radius, about the distance a robot covers in one step at top "
        "speed (0.027).", "ours (JaxNav's r + 0.1 in its units)", low=0.0, low_open=True)
    progress_metric: str = option(
        "euclidean", "The distance d of the progress term: 'euclidean' (the straight line, "
        "thesis Table 3.1) or 'geodesic' (the free-space shortest path around this "
        "episode's walls and obstacles, mapf_env.geodesic on the grid of "
        "mapf_env.free_space, so that driving around a wall toward a door is progress and "
        "driving into it is not). Without obstacles the two are the same (the walls are "
        "convex). Costs one Dijkstra search per robot at reset (about 1 ms each on the "
        "default 100 x 100 grid).", "ours (a globally guided reward)",
        choices=("euclidean", "geodesic"))
    max_cycles: int = option(128, "Step limit; reaching it truncates the episode.",
                              "thesis §3.2 (128-step episodes)", low=1)
    progress_weight: float = option(
        1.0, "Weight of the progress term d(t-1) - d(t) (distance to goal).",
        "thesis Table 3.1")
    shared_progress: bool = option(
        False, "Every robot receives the SUM of all robots' progress terms instead of its own, "
        "as VMAS's navigation scenario does by default (shared_rew=True), so the progress "
        "term grows with N while the collision term stays per robot. The thesis' Table 3.1 "
        "defines progress per robot; whether its VMAS runs shared it is not stated.",
        "VMAS navigation (shared_rew); default ours (Table 3.1 as written)")
    collision_reward: float = option(-1.0, "Reward per step in collision, per robot.",
                                      "thesis Table 3.1")
    goal_reward: float = option(10.0, "Reward once, on a robot's first arrival at its goal.",
                                 "thesis Table 3.1")
    team_reward: float = option(
        10.0, "Reward to every robot when all robots are on their goals at once (the episode "
        "then terminates).", "thesis Table 3.1")

    # --- rendering ---------------------------------------------------------------------
    map_resolution: int = option(
        64, "Side in pixels of the global map returned by state() (at most 4096: a larger map "
        "would take GiBs of memory).", "thesis §3.1", low=8, high=4096)
    min_map_radius_px: float = option(
        1.0, "Robots and goals are drawn at least this large on the global map so that each "
        "is visible even when smaller than a pixel (>= 0.75 keeps the pixel nearest each "
        "centre at >= 128 of 255).", "ours", low=0.75)
    render_resolution: int = option(512, "Side in pixels of the frames render() returns.",
                                     "ours", low=64)

    # --- API ---------------------------------------------------------------------------
    reset_infos: bool = option(
        True, "reset() returns every step info key with a neutral value, so the info keys "
        "are the same from reset on (TorchRL builds its info spec from the reset infos). "
        "False: empty reset infos, as SuperSuit's vector env needs: it merges each auto-reset's "
        "infos into the episode's last step infos, so full reset infos would overwrite "
        "that step's TimeLimit.truncated and metrics (sb3_ext.vec_env sets False).", "ours")

    def __post_init__(self) -> None:
        check_fields(self)  # types, ranges, choices; numpy scalars become Python's
        object.__setattr__(self, "disc_obstacles", _as_shapes(self.disc_obstacles, 3,
                                                              "disc_obstacles"))
        object.__setattr__(self, "box_obstacles", _as_shapes(self.box_obstacles, 4,
                                                             "box_obstacles"))
        self._check_geometry()
        check_scenario(self)

    @classmethod
    def from_options(cls, **options: Any) -> NavigationConfig:
        """Build a config from keyword options; unknown keys raise `ValueError`.

        The scenario family's defaults fill options that are not given: with
        ``scenario="dense"`` and no ``n_agents``, n_agents is the family's spawn capacity.
        """
        check_known_keys(cls, options, "option(s)")
        return with_defaults(cls(**options), set(options))  # 'dense' fills n_agents

    @property
    def min_spawn_separation(self) -> float:
        """The spawn separation in force: the option, or 2 * agent_radius + 0.05 (VMAS)."""
        if self.spawn_separation is not None:
            return self.spawn_separation
        return 2.0 * self.agent_radius + 0.05

    @property
    def spawn_half_size(self) -> float:
        """Spawn points lie in [-spawn_half_size, spawn_half_size]^2, clear of the walls."""
        return self.half_size - self.agent_radius - self.collision_margin

    @property
    def near_miss_reading(self) -> float:
        """The near-miss distance in force: the option, or 2 * agent_radius."""
        if self.near_miss_distance is not None:
            return self.near_miss_distance
        return 2.0 * self.agent_radius

    @property
    def obs_dim(self) -> int:
        """Length of one robot's observation vector."""
        return (2 + self.lidar_history * self.n_lidar_rays
                + (2 if self.observe_velocity else 0) + (2 if self.observe_position else 0))

    @property
    def substep_dt(self) -> float:
        """Seconds of one physics substep."""
        return self.dt / self.substeps

    def describe(self) -> dict[str, dict[str, Any]]:
        """Each option's value, description and source (`mapf_common.fields.describe`)."""
        return describe(self)


    def _check_geometry(self) -> None:
        if self.spawn_half_size <= 0:
            raise ValueError(
                f"half_size={self.half_size} is too small for agent_radius={self.agent_radius}:"
                f" half_size must exceed agent_radius + collision_margin "
                f"= {self.agent_radius + self.collision_margin}")
        used = self.near_miss_penalty > 0 or self.near_miss_distance is not None
        if used and self.near_miss_reading > self.lidar_range:
            given = "" if self.near_miss_distance is not None else " (None: 2 * agent_radius)"
            raise ValueError(f"near_miss_distance={self.near_miss_reading:g}{given} is out of "
                             f"range; allowed (0, lidar_range={self.lidar_range:g}]: a ray "
                             "never reads more than the LIDAR's range")
        for x, y, r in self.disc_obstacles:
            if r <= 0:
                raise ValueError(f"disc_obstacles: radius must be > 0, got {(x, y, r)}")
        for x0, y0, x1, y1 in self.box_obstacles:
            if not (x1 > x0 and y1 > y0):
                raise ValueError("box_obstacles: each box must have x_max > x_min and "
                                 f"y_max > y_min, got {(x0, y0, x1, y1)}")


def _as_shapes(value: Any, width: int, name: str) -> tuple[tuple[float, ...], ...]:
    """Normalise a sequence of obstacle tuples to a tuple of float tuples of `width`."""
    try:
        shapes = tuple(tuple(float(v) for v in item) for item in value)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a sequence of {width}-number tuples, "
                         f"got {value!r}") from error
    for item in shapes:
        if len(item) != width or not all(math.isfinite(v) for v in item):
            raise ValueError(f"{name}: each entry must be {width} finite numbers, got {item}")
    return shapes


def options_table() -> str:
    """The Markdown table of every option: name, default, source and meaning.

    docs/environment.md holds exactly this table (tests/test_docs.py), so the page cannot drift
    from the fields; after changing a field, paste ``python -c "import mapf_env.config as c;
    print(c.options_table())"`` over it.
    """
    lines = ["| option | default | source | meaning |", "|---|---|---|---|"]
    lines += [f"| `{name}` | {entry['value']!r} | {entry['source']} | {entry['doc']} |"
              for name, entry in NavigationConfig().describe().items()]
    return "\n".join(lines)
