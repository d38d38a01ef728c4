"""Scenario families: the map each episode is played on, drawn from the episode's seed.

Why one module above 450 lines: each family's layout, capacity and checks are one class, and
the episode drawing below them (layouts redrawn until the reachable space holds the robots,
respawns in the family's regions) shares their geometry; about 60 lines are this docstring.

A family is a registered, seeded variant of the navigation task, chosen by the option
``scenario`` (or its own PettingZoo id, see `mapf_env.registration`):

============== =============================================================================
family         layout
============== =============================================================================
``open``       the thesis map: the empty square (plus any static ``disc_obstacles`` /
               ``box_obstacles``); today's default, bit-identical to the env before families
``dense``      the open map filled to its spawn capacity: without an explicit ``n_agents``
               the env gets ``max_agents`` robots (150 at the default separation)
``obstacles``  random discs and boxes covering ``obstacle_fraction`` of the world, redrawn
               every episode
``bottleneck`` a wall across the world with ``n_doors`` doors of ``door_width``, at random
               places, in one of 4 orientations; every robot starts on one side and has its
               goal on the other, so all must pass a door
``rooms``      3 × 3 rooms; every wall between two neighbouring rooms has one door of
               ``door_width`` at a random place; goals are mostly in another room
============== =============================================================================

In ``bottleneck`` and ``rooms`` the LIDAR (range 0.1) cannot see the door a robot needs: local
sensing is not enough, the global map (``state()``, which draws every obstacle) is.

Reachability. For the generated families (all but ``open`` and ``dense``) every layout is
rasterized by `mapf_env.free_space`, and robots and goals are spawned only in the largest
connected part of the free space, so every goal is reachable from every start (for a robot
alone; other robots only move). A layout whose reachable part cannot hold the spawn (its
reachable area in a spawn region is below what ``n_agents`` need at `SPAWN_DENSITY`, or the
spawn fails) is redrawn, up to `MAX_LAYOUT_DRAWS` times; then ``reset`` raises ValueError.

Capacity. `max_agents(config)` is each family's largest robot count that spawns reliably:
``SPAWN_DENSITY * area / (pi d^2 / 4)`` spawn points, ``d`` the spawn separation and ``area``
the free area of a spawn region (on the grid of `mapf_env.free_space`): the whole square for
``open`` / ``dense``; each side of the wall for ``bottleneck``; the square less the walls, doors
closed, for ``rooms``; for ``obstacles``, whose reachable area varies from layout to layout,
the 2nd smallest of 20 layouts drawn from a fixed seed (so about 1 reset in 10 at that count
redraws its layout, and the layouts played there are a little roomier than the family's
average). `SPAWN_DENSITY` = 0.5 is measured on the open map
(random sequential adsorption jams near 0.57 there, 169 robots; 150 and 155 robots spawned
for 40 of 40 seeds, 160 for 8 of 12). A generated family refuses ``n_agents`` above it when
the env is built; ``open`` and ``dense`` keep their old rule (only the densest-packing bound,
`mapf_env.spawn.check_spawnable`), so counts between ``max_agents`` and that bound may spawn
or fail with the spawner's error.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, TypeVar

import numpy as np

from mapf_env.free_space import FreeSpace, cell_size
from mapf_env.spawn import SpawnOptions, spawn_in_region, spawn_points


class FamilyOptions(SpawnOptions, Protocol):
    """The options of a `mapf_env.config.NavigationConfig` the scenario families read.

    The config checks its family on construction (`check_scenario`), so this module must not
    import it back: it reads the config through this protocol.
    """

    scenario: str
    walls: bool
    disc_obstacles: tuple[tuple[float, float, float], ...]
    box_obstacles: tuple[tuple[float, float, float, float], ...]
    obstacle_fraction: float
    n_doors: int
    door_width: float


Options = TypeVar("Options", bound=FamilyOptions)

SPAWN_DENSITY = 0.5
"""Spawn points per free area, as a fraction covered by discs of diameter spawn separation."""
MAX_LAYOUT_DRAWS = 100
"""Layouts drawn per reset before giving up with ValueError (module docstring)."""
CAPACITY_SEED, CAPACITY_LAYOUTS = 0, 20
"""``obstacles``: `max_agents` is the capacity of the 2nd smallest reachable area among this
many layouts drawn from this seed (its reachable area varies much: at obstacle_fraction 0.3
from 28 % to 60 % of the open map's, 100 layouts)."""
WALL_THICKNESS = 0.05
"""Thickness of the ``bottleneck`` and ``rooms`` walls, in units of half_size (1.6 px on the
64 px map at half_size 1, so the global map shows them)."""


@dataclass(frozen=True)
class Layout:
    """One episode's generated geometry (static config obstacles not included).

    Attributes:
        discs: (M, 3) disc obstacles (cx, cy, r).
        boxes: (K, 4) box obstacles (x_min, y_min, x_max, y_max).
        start_region: (4,) box where robots start (and, without `goal_region`, goals lie).
        goal_region: (4,) box of the goals, or None when goals share the start region.
    """

    discs: np.ndarray
    boxes: np.ndarray
    start_region: np.ndarray
    goal_region: np.ndarray | None = None


@dataclass(frozen=True)
class Episode:
    """What ``reset`` needs from a scenario: the episode's obstacles, starts and goals."""

    discs: np.ndarray
    boxes: np.ndarray
    starts: np.ndarray
    goals: np.ndarray
    start_region: np.ndarray | None = None
    """(4,) box the starts were drawn in (and the goals, without `goal_region`); None for a
    scripted layout."""
    goal_region: np.ndarray | None = None
    """(4,) box of the goals, or None when they share `start_region`."""
    allowed: Callable[[np.ndarray], np.ndarray] | None = None
    """The spawn predicate of the layout (in the reachable part of the free space), or None."""


@dataclass(frozen=True)
class Scenario:
    """A family of maps; subclasses draw one layout per episode from the env's rng.

    Attributes:
        name: the value of the ``scenario`` option.
        tests: what the family tests (the scenario table of docs/environment.md).
    """

    name: str
    tests: str

    generated = True
    """Whether layouts are drawn per episode (False: the open map's fixed geometry)."""
    fills_to_capacity = False
    """Whether n_agents defaults to `max_agents` (``dense``)."""
    options = ()
    """The family's own options, a tuple of names; other families ignore them."""
    needs_walls = False
    """Whether interior walls need the boundary walls (``walls=True``) to close the map."""

    def draw(self, config: FamilyOptions, rng: np.random.Generator) -> Layout:
        """One layout, from `rng`."""
        raise NotImplementedError

    def check(self, config: FamilyOptions) -> None:
        """ValueError when the family's options cannot make a layout (none by default)."""

    def max_agents(self, config: FamilyOptions) -> int:
        """The largest robot count that spawns reliably (module docstring)."""
        raise NotImplementedError


@dataclass(frozen=True)
class OpenMap(Scenario):
    """The thesis map: no generated obstacles; robots and goals anywhere (today's spawn).

    Attributes:
        fills_to_capacity: without an explicit ``n_agents`` the env gets `max_agents`.
    """

    fills_to_capacity: bool = False
    generated = False

    def max_agents(self, config: FamilyOptions) -> int:
        """Spawn capacity of the square, less the static obstacles."""
        free = _free_space(config, _static_discs(config), _static_boxes(config))
        return _robots(config, free.area(_spawn_square(config), main_only=False), 2)


@dataclass(frozen=True)
class RandomObstacles(Scenario):
    """Random discs and boxes covering ``obstacle_fraction`` of the world, per episode.

    Shapes are drawn one after another (each a disc or a box with equal chance, centred
    anywhere in the world) until their union covers the fraction, measured on a grid. Discs
    have radii in `disc_radius`, boxes sides in `box_side` (fractions of half_size).
    """

    disc_radius: tuple[float, float] = (0.05, 0.15)
    box_side: tuple[float, float] = (0.05, 0.3)
    coverage_cells: int = 64
    options = ("obstacle_fraction",)

    def draw(self, config: FamilyOptions, rng: np.random.Generator) -> Layout:
        """Shapes until the union covers ``obstacle_fraction`` (the first prefix that does)."""
        h, fraction = config.half_size, config.obstacle_fraction
        discs, boxes = np.empty((0, 3)), np.empty((0, 4))
        if fraction > 0:
            centres = -h + (np.arange(self.coverage_cells) + 0.5) * (2 * h / self.coverage_cells)
            xs, ys = centres[None, None, :], centres[None, :, None]
            mean_area = (0.5 * math.pi * np.mean(np.square(self.disc_radius)) * h * h +
                0.5 * np.mean(self.box_side) ** 2 * h * h)
            covered = np.zeros((self.coverage_cells, self.coverage_cells), bool)
            while True:  # a batch of about twice the needed shapes; another if overlaps ate it
                count = math.ceil(2.0 * fraction * 4 * h * h / mean_area) + 4
                is_disc = rng.random(count) < 0.5
                centre = rng.uniform(-h, h, (count, 2))
                radius = rng.uniform(*self.disc_radius, count) * h
                half = rng.uniform(*self.box_side, (count, 2)) * (h / 2)
                inside = np.empty((count, *covered.shape), bool)  # each shape's cells
                cx, cy = centre[:, 0, None, None], centre[:, 1, None, None]
                d, b = is_disc, ~is_disc
                inside[d] = (xs - cx[d]) ** 2 + (ys - cy[d]) ** 2 <= radius[d, None, None] ** 2
                inside[b] = ((np.abs(xs - cx[b]) <= half[b, 0, None, None])
                             & (np.abs(ys - cy[b]) <= half[b, 1, None, None]))
                union = np.logical_or.accumulate(inside | covered, axis=0)
                reached = union.mean(axis=(1, 2)) >= fraction
                used = int(np.argmax(reached)) + 1 if reached.any() else count
                discs = np.concatenate([discs, np.column_stack(
                    [centre[:used][is_disc[:used]], radius[:used][is_disc[:used]]])])
                box_centre, box_half = centre[:used][~is_disc[:used]], half[:used][~is_disc[:used]]
                new_boxes = np.clip(np.column_stack([box_centre - box_half,
                                                     box_centre + box_half]), -h, h)
                boxes = np.concatenate([boxes, new_boxes])
                covered = union[used - 1]
                if reached.any():
                    break
        return Layout(discs, boxes, _spawn_square(config))

    def max_agents(self, config: FamilyOptions) -> int:
        """Capacity of a roomy-enough layout: the 2nd smallest reachable area of 20 layouts.

        The layouts come from a fixed seed (`CAPACITY_SEED`), so the count depends on the
        options only. At this count about 1 reset in 10 redraws its layout.
        """
        return _sampled_capacity(dataclasses.replace(config, n_agents=1))


@dataclass(frozen=True)
class Bottleneck(Scenario):
    """A wall through the centre with ``n_doors`` doors; starts on one side, goals on the other.

    The wall is drawn vertically with starts on the left, then the whole layout is turned by a
    random multiple of 90 degrees. Door k lies at a uniform place in the k-th of ``n_doors``
    equal stretches of the wall.
    """

    options = ("n_doors", "door_width")
    needs_walls = True

    def draw(self, config: FamilyOptions, rng: np.random.Generator) -> Layout:
        """Wall boxes between the doors and the two side regions, turned by k * 90 degrees."""
        h, n, width = config.half_size, config.n_doors, config.door_width
        stretch = 2.0 * h / n
        low = -h + stretch * np.arange(n) + width / 2
        door = rng.uniform(low, low + stretch - width)  # door centres, one per stretch
        edges = np.concatenate([[-h], np.column_stack([door - width / 2,
                                                       door + width / 2]).ravel(), [h]])
        y0, y1 = edges[0::2], edges[1::2]
        keep = y1 > y0  # a door flush with the world's edge leaves no box there
        t = WALL_THICKNESS * h / 2
        boxes = np.column_stack([np.full(n + 1, -t), y0, np.full(n + 1, t), y1])[keep]
        s, gap = config.spawn_half_size, t + config.agent_radius + config.collision_margin
        starts, goals = np.array([-s, -s, -gap, s]), np.array([gap, -s, s, s])
        turns = int(rng.integers(4))
        return Layout(np.empty((0, 3)), _turn_boxes(boxes, turns),
                      _turn_boxes(starts[None], turns)[0], _turn_boxes(goals[None], turns)[0])

    def check(self, config: FamilyOptions) -> None:
        """The doors must fit the wall, and be wide enough to pass and to be seen as open."""
        _check_door_width(config)
        if config.n_doors * config.door_width > config.half_size:
            raise ValueError(
                f"scenario 'bottleneck': n_doors * door_width = {config.n_doors} * "
                f"{config.door_width:g} must be at most half_size = {config.half_size:g} (at "
                "most a quarter of the wall open); lower n_doors or door_width")

    def max_agents(self, config: FamilyOptions) -> int:
        """Spawn capacity of the smaller side (each side holds one point per robot)."""
        layout = self.draw(config, np.random.default_rng(0))
        free = _free_space(config, _static_discs(config),
                           np.concatenate([_static_boxes(config), layout.boxes]))
        area = min(free.area(layout.start_region, main_only=False),
                   free.area(layout.goal_region, main_only=False))
        return _robots(config, area, 1)


@dataclass(frozen=True)
class Rooms(Scenario):
    """`per_side` × `per_side` rooms; one door of ``door_width`` in every wall between two.

    Each interior wall line is cut into one stretch per room it separates; a stretch gets its
    door at a uniform place that keeps clear of the crossing walls.
    """

    per_side: int = 3
    options = ("door_width",)
    needs_walls = True

    def draw(self, config: FamilyOptions, rng: np.random.Generator) -> Layout:
        """Two wall boxes around each door, for the vertical and the horizontal lines."""
        return Layout(np.empty((0, 3)), self._walls(config, rng), _spawn_square(config))

    def _walls(self, config: FamilyOptions, rng: np.random.Generator | None) -> np.ndarray:
        """Wall boxes; with `rng` None the walls have no doors (a capacity lower bound)."""
        h, p, width = config.half_size, self.per_side, config.door_width
        room, t = 2.0 * h / p, WALL_THICKNESS * h / 2
        lines = -h + room * np.arange(1, p)  # (p - 1,) interior line positions
        line, stretch = (a.ravel() for a in np.meshgrid(lines, np.arange(p), indexing="ij"))
        start = -h + room * stretch  # each stretch runs [start, start + room] along its line
        low, high = start + t + width / 2, start + room - t - width / 2
        boxes = []
        for vertical in (True, False):
            if rng is None:
                pieces = [(start, start + room)]
            else:
                door = rng.uniform(low, high)
                pieces = [(start, door - width / 2), (door + width / 2, start + room)]
            for a, b in pieces:
                across = np.column_stack([line - t, a, line + t, b])  # vertical wall boxes
                boxes.append(across if vertical else across[:, [1, 0, 3, 2]])
        return np.concatenate(boxes)

    def check(self, config: FamilyOptions) -> None:
        """A door and the walls' thickness must fit a room's side, doors wide enough."""
        _check_door_width(config)
        room = 2.0 * config.half_size / self.per_side
        if config.door_width + WALL_THICKNESS * config.half_size > room / 2:
            raise ValueError(
                f"scenario 'rooms': door_width={config.door_width:g} does not fit a room's "
                f"wall of {room:g}; at most {room / 2 - WALL_THICKNESS * config.half_size:g}")

    def max_agents(self, config: FamilyOptions) -> int:
        """Spawn capacity of the square less the walls (closed doors: a lower bound)."""
        boxes = np.concatenate([_static_boxes(config), self._walls(config, None)])
        free = _free_space(config, _static_discs(config), boxes)
        return _robots(config, free.area(_spawn_square(config), main_only=False), 2)


SCENARIOS: dict[str, Scenario] = {scenario.name: scenario for scenario in (
    OpenMap("open", "the thesis task: reach your goal among moving robots, local sensing "
            "suffices"),
    OpenMap("dense", "crowding: the open map at its spawn capacity (every robot is in "
            "every other's way)", fills_to_capacity=True),
    RandomObstacles("obstacles", "navigating around static clutter that changes every "
                    "episode, seen by LIDAR and drawn in state()"),
    Bottleneck("bottleneck", "finding a door out of LIDAR range (state() shows it) and "
               "queueing through it: all robots must cross the wall"),
    Rooms("rooms", "planning beyond local sensing: goals in other rooms, reached through "
          "doors the robot cannot see"),
)}
"""Every family by name, the valid values of the ``scenario`` option."""


def scenario_of(config: FamilyOptions) -> Scenario:
    """The config's family; ValueError listing the valid names for an unknown one."""
    scenario = SCENARIOS.get(config.scenario) if isinstance(config.scenario, str) else None
    if scenario is None:
        raise ValueError(f"scenario={config.scenario!r} is not a scenario family; valid: "
                         f"{sorted(SCENARIOS)}")
    return scenario


def check_scenario(config: FamilyOptions) -> None:
    """ValueError for an unknown family or family options that cannot make a layout.

    ``bottleneck`` and ``rooms`` need ``walls=True``: their walls end at the square's edges,
    and without the boundary a robot walks around a wall's end.
    """
    scenario = scenario_of(config)
    if scenario.needs_walls and not config.walls:
        raise ValueError(f"scenario {scenario.name!r} needs walls=True: its walls end at the "
                         "square's edges, and without the boundary walls robots walk around "
                         "them; use walls=True or scenario 'open' / 'obstacles'")
    scenario.check(config)


def _warn_foreign_options(scenario: Scenario, given: set[str]) -> None:
    """One warning for options of other families given to `scenario` (they are ignored)."""
    own = set(scenario.options)
    foreign = sorted(name for family in SCENARIOS.values() for name in family.options
                     if name in given and name not in own)
    if foreign:
        owners = {name: sorted(family.name for family in SCENARIOS.values()
                               if name in family.options) for name in dict.fromkeys(foreign)}
        where = ", ".join(f"{name} ({' and '.join(families)} only)"
                          for name, families in owners.items())
        warnings.warn(f"scenario {scenario.name!r} ignores the option(s) {where}",
                      UserWarning, stacklevel=4)


def max_agents(config: FamilyOptions) -> int:
    """The config's family's largest robot count that spawns reliably (module docstring).

    Depends on the geometry options (half_size, agent_radius, spawn separation, static
    obstacles, obstacle_fraction, doors), not on n_agents. Later sweeps go up to it.
    """
    return scenario_of(config).max_agents(config)


def check_capacity(config: FamilyOptions) -> None:
    """ValueError when a generated family cannot hold ``n_agents`` (called when an env is built)."""
    scenario = scenario_of(config)
    if scenario.generated and config.n_agents > (limit := scenario.max_agents(config)):
        raise ValueError(
            f"n_agents={config.n_agents} does not fit scenario {scenario.name!r}: its layouts "
            f"hold at most {limit} robots (mapf_env.scenarios.max_agents) with these options"
            + (f" (obstacle_fraction={config.obstacle_fraction:g})"
               if scenario.name == "obstacles" else "")
            + "; lower n_agents, obstacle_fraction or spawn_separation, or raise half_size")


def with_defaults(config: Options, given: set[str]) -> Options:
    """`config` with the family's default robot count where ``n_agents`` was not `given`.

    ``dense`` fills the map: its n_agents defaults to `max_agents`. Options of other
    families among `given` are ignored, with one warning naming them.
    """
    scenario = scenario_of(config)
    _warn_foreign_options(scenario, given)
    if "n_agents" in given or not scenario.fills_to_capacity:
        return config
    return dataclasses.replace(config, n_agents=scenario.max_agents(config))


def draw_episode(config: FamilyOptions, rng: np.random.Generator) -> Episode:
    """This episode's obstacles (static and generated) and spawned starts and goals."""
    scenario = scenario_of(config)
    n = config.n_agents
    static_discs, static_boxes = _static_discs(config), _static_boxes(config)
    separation = config.min_spawn_separation
    clearance = config.agent_radius + config.collision_margin
    if not scenario.generated:  # the spawn of the env before families, draw for draw
        points = spawn_points(rng, 2 * n, config.spawn_half_size, separation,
                              clearance=clearance, disc_obstacles=static_discs,
                              box_obstacles=static_boxes)
        points = points[rng.permutation(2 * n)]
        return Episode(static_discs, static_boxes, points[:n], points[n:].copy(),
                       _spawn_square(config))
    needed = math.pi * separation * separation / 4.0 / SPAWN_DENSITY  # free area per point
    best_room, failed_spawns = 0.0, 0
    for _ in range(MAX_LAYOUT_DRAWS):
        layout = scenario.draw(config, rng)
        discs = np.concatenate([static_discs, layout.discs])
        boxes = np.concatenate([static_boxes, layout.boxes])
        free = _free_space(config, discs, boxes)
        groups = ([(layout.start_region, 2 * n)] if layout.goal_region is None else
            [(layout.start_region, n), (layout.goal_region, n)])
        room = min(free.area(region) / (count * needed) for region, count in groups)
        best_room = max(best_room, room)
        if room < 1.0:  # too little reachable room for the spawn: draw another layout
            continue
        try:
            placed: list[np.ndarray] = []
            for region, count in groups:
                placed.append(spawn_in_region(
                    rng, count, region, separation, clearance, discs, boxes,
                    allowed=free.in_main, avoid=np.concatenate(placed) if placed else None))
        except ValueError:
            failed_spawns += 1
            continue
        if layout.goal_region is None:
            points = placed[0][rng.permutation(2 * n)]
            starts, goals = points[:n], points[n:].copy()
        else:
            starts, goals = placed
        return Episode(discs, boxes, starts, goals, layout.start_region, layout.goal_region,
                       free.in_main)
    raise ValueError(
        f"scenario {scenario.name!r}: none of {MAX_LAYOUT_DRAWS} layouts had room for "
        f"n_agents={n} robots and their goals where every goal is reachable (the roomiest "
        f"had {best_room:.0%} of the reachable area they need; {failed_spawns} layouts with "
        "enough area failed to spawn); lower n_agents"
        + (" or obstacle_fraction" if scenario.name == "obstacles" else "")
        + ", or keep static obstacles off the doors and spawn regions")


def draw_respawn(config: FamilyOptions, episode: Episode, rng: np.random.Generator,
                 count: int, avoid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """New starts and goals for `count` robots whose attempts ended (``contact_response``).

    Drawn by the family's rules of `draw_episode`, in this episode's layout: in the start
    region (the goals in the goal region where the family has one, e.g. across the
    ``bottleneck`` wall; else starts and goals are drawn together and shuffled, as at reset),
    in the reachable free space, ``agent_radius + collision_margin`` clear of every obstacle
    and the spawn separation from each other and from every point of `avoid` (the other
    robots' positions and goals). One vectorized sampler call per region (`spawn_in_region`,
    bounded rounds); ValueError when the scene is too crowded to place them.
    """
    separation = config.min_spawn_separation
    clearance = config.agent_radius + config.collision_margin
    try:
        if episode.goal_region is None:
            points = spawn_in_region(rng, 2 * count, episode.start_region, separation,
                                     clearance, episode.discs, episode.boxes,
                                     allowed=episode.allowed, avoid=avoid)
            points = points[rng.permutation(2 * count)]
            return points[:count], points[count:].copy()
        starts = spawn_in_region(rng, count, episode.start_region, separation, clearance,
                                 episode.discs, episode.boxes, allowed=episode.allowed,
                                 avoid=avoid)
        goals = spawn_in_region(rng, count, episode.goal_region, separation, clearance,
                                episode.discs, episode.boxes, allowed=episode.allowed,
                                avoid=np.concatenate([avoid, starts]))
    except ValueError as error:
        raise ValueError(f"contact_response='respawn': no room to respawn {count} robot(s) "
                         f"clear of the other robots and goals ({error}); lower "
                         "n_agents") from error
    return starts, goals


def _robots(config: FamilyOptions, area: float, points_per_robot: int) -> int:
    """Robots whose spawn points fit `area` at `SPAWN_DENSITY`."""
    d = config.min_spawn_separation
    return int(SPAWN_DENSITY * area / (math.pi * d * d / 4.0)) // points_per_robot


@functools.lru_cache(maxsize=64)
def _sampled_capacity(config: FamilyOptions) -> int:
    """`RandomObstacles.max_agents` for a config (n_agents normalised away: it is a cache key)."""
    scenario, rng = scenario_of(config), np.random.default_rng(CAPACITY_SEED)
    areas = []
    for _ in range(CAPACITY_LAYOUTS):
        layout = scenario.draw(config, rng)
        free = _free_space(config, np.concatenate([_static_discs(config), layout.discs]),
                           np.concatenate([_static_boxes(config), layout.boxes]))
        areas.append(free.area(layout.start_region))
    return _robots(config, sorted(areas)[1], 2)


def _free_space(config: FamilyOptions, discs: np.ndarray, boxes: np.ndarray) -> FreeSpace:
    return FreeSpace(half_size=config.half_size, agent_radius=config.agent_radius,
                     walls=config.walls, disc_obstacles=discs, box_obstacles=boxes)


def _spawn_square(config: FamilyOptions) -> np.ndarray:
    s = config.spawn_half_size
    return np.array([-s, -s, s, s])


def _static_discs(config: FamilyOptions) -> np.ndarray:
    return np.array(config.disc_obstacles, dtype=np.float64).reshape(-1, 3)


def _static_boxes(config: FamilyOptions) -> np.ndarray:
    return np.array(config.box_obstacles, dtype=np.float64).reshape(-1, 4)


def _turn_boxes(boxes: np.ndarray, turns: int) -> np.ndarray:
    """Boxes (K, 4) turned by `turns` * 90 degrees counter-clockwise about the origin.

    A quarter turn (x, y) -> (-y, x) maps [x0, x1] x [y0, y1] to [-y1, -y0] x [x0, x1].
    """
    for _ in range(turns % 4):
        boxes = np.column_stack([-boxes[:, 3], boxes[:, 0], -boxes[:, 1], boxes[:, 2]])
    return boxes


def _check_door_width(config: FamilyOptions) -> None:
    """Doors at least 3 robot diameters wide (and seen as open by `mapf_env.free_space`)."""
    least = max(6.0 * config.agent_radius,
                2.0 * config.agent_radius + 3.0 * cell_size(config.half_size, config.agent_radius))
    if config.door_width < least:
        raise ValueError(
            f"door_width={config.door_width:g} is too narrow for scenario "
            f"{config.scenario!r}: at least 3 robot diameters and 3 grid cells of the "
            f"reachability check, {least:g} with these options")

