"""The navigation environment: a PettingZoo `ParallelEnv` orchestrating world, LIDAR, rewards.

Why one long module (about 850 lines): the env's class docstring is its spec (spaces, reward
terms, termination and truncation, every option's effect, about 170 lines), and the class is
the one orchestration of reset, step, spaces, state and render; what it orchestrates lives
elsewhere (`mapf_env.world`, `mapf_env.lidar`, `mapf_env.rewards`, `mapf_env.metrics`,
`mapf_env.scenarios`, `mapf_env.global_map`, `mapf_env.frame`). Splitting the class would
split the spec from the code it describes.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from mapf_env.config import NavigationConfig
from mapf_env.free_space import FreeSpace
from mapf_env.geodesic import GoalDistances, path_lengths
from mapf_env.global_map import GlobalMapRenderer
from mapf_env.lidar import cast_lidar, ray_directions
from mapf_env.metrics import PENDING, EpisodeTracker
from mapf_env.neighbors import self_pairs
from mapf_env.observation_units import observation_divisors
from mapf_env.orca.dynamics import VelocityModel
from mapf_env.rewards import RewardTerms, collision_flags, near_miss_flags, reward_terms
from mapf_env.scenarios import Episode, check_capacity, draw_episode, draw_respawn, scenario_of
from mapf_env.spawn import check_spawnable, clear_of_obstacles
from mapf_env.world import PhysicsWorld

AgentID = str


_INFO_TEMPLATE: dict[str, Any] = {
    "reward_progress": 0.0, "reward_collision": 0.0, "reward_goal": 0.0, "reward_team": 0.0,
    "reward_near_miss": 0.0, "on_goal": False, "in_collision": False,
    "TimeLimit.truncated": False, **PENDING}
"""An agent's info before its step values are set: every key, neutral values."""


class NavigationEnv(ParallelEnv):
    """Continuous multi-agent pathfinding: N disc robots drive to their own goals.

    A PettingZoo ParallelEnv (``mapf_env.navigation_v0``) reproducing the task of the WM-MAPPO
    thesis (UVic 2024, §3.1). Robots are pymunk discs in the square
    ``[-half_size, half_size]^2`` (walls on by default), pushed by 2-D forces, colliding
    elastically. Each robot senses only a LIDAR (distances, no identities) and the vector to
    its goal. A 64x64 RGB image of the whole scene, ``state()``, feeds the world model.

    ## Agents
    ``possible_agents = ["agent_0", ..., "agent_{N-1}"]``. Every robot stays in ``agents``
    until the episode ends (robots on their goal keep being simulated and may be pushed off),
    because SuperSuit's parameter sharing cannot handle agents that leave. With
    ``contact_response="respawn"`` a robot whose attempt ends stays in ``agents`` too (below).

    ## Action space (per agent)
    ``Box(-1, 1, (2,), float32)``: the force (Fx, Fy) in world axes, multiplied by
    ``force_multiplier``. An action is 2 finite real numbers: a float, integer (or bool) array
    or sequence of shape (2,); values outside [-1, 1] are clipped. NaN/inf, a wrong shape, a
    non-real dtype (strings, complex, objects such as None), a missing or an unknown
    agent raise ``ValueError`` naming the (first) offending agent and what was wrong, and
    leave the env unchanged. In the AEC view (``mapf_env.env``) each action is checked when
    it is given, so a rejected action leaves the same agent to act.

    ## Observation space (per agent)
    ``Box(float32, (2 + k R [+ 2] [+ 2],))`` with R = ``n_lidar_rays``, k = ``lidar_history``:

    | index | meaning | range |
    |---|---|---|
    | 0, 1 | goal displacement (goal - position), world units | ±2 half_size (walls), else ±inf |
    | 2 .. 1+R | LIDAR distance of ray k (angle 2 pi k / R), from the centre | [0, lidar_range] |
    | 2+jR .. 1+(j+1)R | the scan of j steps before (j = 1 .. k-1) | [0, lidar_range] |
    | next two | own velocity, only with ``observe_velocity=True`` | unbounded |
    | last two | own position (x, y) / half_size, with ``observe_position=True`` | ±1 (walls) |

    The LIDAR sees other robots, walls and obstacles, never goals; ``lidar_range`` means
    nothing was hit. Optional Gaussian noise (``lidar_noise_std``) is clipped to the range.
    With ``lidar_history=k`` the observation holds the last k scans, newest first (as seen,
    noise included), so the current scan stays at 2 .. 1+R; at ``reset`` the scans before
    the first are copies of it (copy-padded: zeros would read as obstacles touching every
    ray).

    ## State
    ``state()`` returns the global map, ``Box(0, 255, (S, S, 3), uint8)`` with S =
    ``map_resolution``: channel 0 robots, channel 1 goals, channel 2 walls and obstacles,
    anti-aliased coverage; every robot and goal at least ``min_map_radius_px`` large. Image
    row 0 is the top (y = half_size). See ``mapf_env.global_map``.

    ## Containment
    After every step (and after ``reset``) every robot's centre is at least
    ``(1 - penetration_tolerance) * agent_radius`` (r/2 by default) inside the walls and at
    least that far outside every obstacle, whatever the actions and the number of robots (up
    to rounding, about 1e-16 world units), and no robot is ever pushed through an obstacle
    within a step. pymunk's contacts alone let a robot that a crowd crushes into a wall or a
    thin obstacle go through it; a backstop puts such robots back on the side they came from,
    and never touches ordinary contacts (see ``mapf_env.world``). So every observation lies
    in ``observation_space``.

    ## Contacts
    A robot is *in collision* when another robot's surface is closer than
    ``collision_margin`` after a step (info ``in_collision``; it drives the collision reward
    and the collision metrics). With ``on_collision="none"`` (default) contacts are pymunk's
    elastic impulses only, so a robot can push through a crowd at the price of the collision
    reward. ``on_collision="stop"`` makes contacts hard, as in grid MAPF where a move into an
    occupied cell is cancelled: after every step each robot in collision loses its velocity
    (positions untouched, so the containment guarantee holds) and starts the next step at
    rest, so that pushing through costs time. The rule is deterministic; the elastic bounce
    within the step still happens.

    ## Contact response (a training mode)
    ``contact_response="none"`` (default): a contact ends nothing. ``"respawn"``: Long et
    al.'s (ICRA 2018) per-robot reset. Every robot in collision after a step ends its
    *attempt* (each robot of a colliding pair is in collision, so both do): it receives
    ``contact_end_reward`` (default -10, about minus ``goal_reward``) once, added to that
    step's ``reward_collision``; its ``terminations`` entry is True for that step (its info's
    ``"TimeLimit.truncated"`` False, even at the step limit); and it is moved to a new start
    with a new goal, drawn from ``np_random`` by the scenario family's rules (the start
    region, and the goal region across the ``bottleneck`` wall, in the reachable free space,
    clear of every obstacle and at least the spawn separation from every other robot and
    goal), at rest, its LIDAR history restarted. The observation returned for it is the first
    observation of the new attempt; the other robots' observations see it there (their
    history not shifted twice); ``state()`` draws the new goals. The scene goes on and
    ``agents`` keeps all N robots, so this mode breaks PettingZoo's rule that a terminated
    agent leaves: it is meant for training (``sb3_ext``: that robot's sub-env sees done and a
    fresh first observation), and evaluation keeps "none". At the step that ends the episode
    (all on goal, or ``max_cycles``) a robot in collision is penalised and terminated but not
    moved. The same seed gives the same trajectory. `attempts_ended` gives the step's robots
    for `step_arrays`. A scripted layout in ``reset`` options is refused in this mode.
    Episode metrics then describe each robot's *current attempt* for its arrival (reached,
    the goal reward once per attempt, on goal, cost, extra time from the attempt's start)
    and the whole episode for returns, collisions, contacts and ``safe``; the diagnostic
    ``respawns_per_agent`` counts the moves (`mapf_env.metrics`, "Attempts").

    ## Rewards (per agent, weights in the config; thesis Table 3.1)
    ``progress_weight * (d(t-1) - d(t))`` (d = distance to goal; with ``shared_progress`` the
    sum of every robot's, as VMAS shares it) ``+ collision_reward`` per step
    with another robot's surface closer than ``collision_margin`` ``+ goal_reward`` once, at the
    first arrival within ``goal_radius`` ``+ team_reward`` to everyone when all robots are on
    their goals at once ``- near_miss_penalty`` per step where a ray of the robot's own
    (noise-free) LIDAR reads less than ``near_miss_distance`` (default 2 ``agent_radius``;
    the penalty is 0 by default: the thesis has no such term). d is the straight-line distance,
    or with ``progress_metric="geodesic"`` the free-space shortest path around this
    episode's walls and obstacles (`mapf_env.geodesic.GoalDistances.path_distance`, one
    Dijkstra search per robot at ``reset``; the same as the straight line without
    obstacles), so that in the obstacle families driving round toward a door is progress.

    ## Infos
    Every agent's info holds the same keys from ``reset`` to the last step (TorchRL builds
    its info spec from the reset infos; option ``reset_infos=False`` gives empty reset infos,
    which SuperSuit's vector env needs, see `NavigationConfig`):

    - the step's reward terms ``reward_progress``, ``reward_collision``, ``reward_goal``,
      ``reward_team``, ``reward_near_miss`` (0 at reset), the flags ``on_goal`` and
      ``in_collision``, and ``"TimeLimit.truncated"`` (see below);
    - the episode metrics of ``mapf_env.metrics``: the team's as ``metric_<name>`` (the same
      for all agents) and the agent's own as ``agent_<name>``, with the flag
      ``episode_over``. Until the step that ends the episode they are 0.0 and False; there
      they hold the episode's values and True. ``mapf_env.metrics.episode_metrics(info)`` and
      ``own_metrics(info)`` read them back as dicts (None before the end).

    ## Episode end

    - All robots on their goals at the same step: ``terminations`` all True. (With
      ``contact_response="respawn"`` a single robot's entry is True at the step a contact
      ends its attempt; the episode goes on.)
    - ``max_cycles`` steps (default 128): ``truncations`` all True and every agent's info has
      ``"TimeLimit.truncated": True`` (False at every other step, so SB3 bootstraps through
      SuperSuit only at the step limit).

    After the last step ``agents`` is empty.

    ## Scenario families
    Option ``scenario`` (`mapf_env.scenarios`): ``open`` (default, the thesis map), ``dense``
    (open, n_agents defaults to its spawn capacity), ``obstacles`` (random discs and boxes
    covering ``obstacle_fraction``), ``bottleneck`` (a wall with ``n_doors`` doors; starts on
    one side, goals on the other), ``rooms`` (3 x 3 rooms joined by doors). Generated layouts
    are drawn at every ``reset`` from ``np_random`` (static ``disc_obstacles`` /
    ``box_obstacles`` are added to them) and reach the physics, the LIDAR, ``state()`` and
    ``render()``; robots and goals spawn only where every goal is reachable, and a layout
    without room for that is redrawn (100 times at most, then ``ValueError``).
    ``mapf_env.max_agents(config)`` is a family's spawn capacity; each family has its PettingZoo
    id ``mapf_env/navigation-<family>-v0`` (`mapf_env.registration`).

    ## Arguments
    ``render_mode``: None, ``"rgb_array"`` (``render()`` returns a ``render_resolution``
    square RGB frame with robots, goals, LIDAR rays, walls and obstacles; it also accepts
    RLlib's ``ParallelPettingZooEnv.render()`` argument, see `render`) or ``"human"`` (the
    same frames in a window, `mapf_env.window`, shown at every ``reset`` and ``step`` at
    ``render_fps``; ``render()`` returns None; needs the ``human`` extra, pygame, and a
    display). Every other keyword
    is a field of ``mapf_env.config.NavigationConfig`` (defaults, ranges and sources there);
    unknown keys and out-of-range values raise ``ValueError``.

    ## Seeding
    All randomness (layouts, spawns, LIDAR noise) comes from ``np_random``, seeded by
    ``reset(seed)``;
    the pymunk space is rebuilt on every reset, so the same seed and actions give bit-identical
    trajectories.

    ## Deviations from the thesis
    Walls on by default (the thesis map had none); pymunk impulse contacts instead of VMAS
    soft contacts; our own goal radius (0.05) and physical constants from VMAS.

    ## Version history
    v0: first release. 2026-12: the info keys are constant from ``reset`` on; the episode
    metrics moved from the end-of-episode dicts ``"metrics"`` / ``"agent_metrics"`` to the
    flat ``metric_<name>`` / ``agent_<name>`` entries (dynamics and rewards unchanged).
    2026-12: the collision-aware metrics (``metric_agent_success_collision_free``,
    ``metric_episode_success_collision_free``, ``metric_collision_rate``,
    ``agent_reached_goal_collision_free``) and the option ``on_collision`` (default "none":
    trajectories unchanged); scenario families (option ``scenario``; the default ``open`` is
    unchanged). 2026-12: the objective options ``near_miss_penalty`` / ``near_miss_distance``
    (info ``reward_near_miss``, episode metric ``return_near_miss``), ``lidar_history`` and
    ``progress_metric``; their defaults give the same trajectories as before. 2026-12: the
    options ``contact_response`` / ``contact_end_reward`` (default "none": trajectories
    unchanged) and the diagnostic metric ``respawns_per_agent`` (0 without respawn).
    """

    metadata = {  # noqa: RUF012 (PettingZoo reads a plain class attribute)
        "render_modes": ["human", "rgb_array"],
        "name": "navigation_v0",
        "is_parallelizable": True,
        "render_fps": 10,
    }

    def __init__(self, render_mode: str | None = None, **options: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r} is not supported; allowed: None or "
                             f"{self.metadata['render_modes']} (write videos with "
                             "mapf_env.video.write_video)")
        self.config = NavigationConfig.from_options(**options)
        self.render_mode = render_mode
        self._window = None
        if render_mode == "human":  # the extra is checked now, the display at the first frame
            from mapf_env.window import HumanWindow

            self._window = HumanWindow("mapf_env navigation_v0", self.metadata["render_fps"])
        cfg = self.config
        self.possible_agents = [f"agent_{i}" for i in range(cfg.n_agents)]
        self.agents: list[AgentID] = []
        self._index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self._lidar_directions = ray_directions(cfg.n_lidar_rays)
        self._discs = np.array(cfg.disc_obstacles, dtype=np.float64).reshape(-1, 3)
        self._boxes = np.array(cfg.box_obstacles, dtype=np.float64).reshape(-1, 4)
        self._neighbour_cutoff = max(cfg.lidar_range + cfg.agent_radius,
                                     2 * cfg.agent_radius + cfg.collision_margin)
        check_spawnable(cfg)  # ValueError above the densest-packing bound
        check_capacity(cfg)  # and above a generated scenario family's capacity
        self._scenario = scenario_of(cfg)
        self._observation_space = _observation_space(cfg)
        # observation_units='unit': each value divided by its scale (None: world units)
        self._divisors = (observation_divisors(cfg).astype(np.float32)
                          if cfg.observation_units == "unit" else None)
        self._action_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.state_space = gymnasium.spaces.Box(
            0, 255, (cfg.map_resolution, cfg.map_resolution, 3), np.uint8)
        self._map_renderer = GlobalMapRenderer(
            resolution=cfg.map_resolution, half_size=cfg.half_size,
            agent_radius=cfg.agent_radius, goal_radius=cfg.goal_radius,
            min_radius_px=cfg.min_map_radius_px, walls=cfg.walls,
            disc_obstacles=self._discs, box_obstacles=self._boxes)
        self.np_random, _ = seeding.np_random()
        self._warned_reset_options: set[str] = set()
        self._world: PhysicsWorld | None = None

    # --- spaces ---------------------------------------------------------------------------
    def observation_space(self, agent: AgentID) -> gymnasium.spaces.Box:
        """The same Box object for every agent and every call."""
        self._check_agent(agent)
        return self._observation_space

    def action_space(self, agent: AgentID) -> gymnasium.spaces.Box:
        """The same Box object for every agent and every call."""
        self._check_agent(agent)
        return self._action_space

    # --- episode --------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None
              ) -> tuple[dict[AgentID, np.ndarray], dict[AgentID, dict]]:
        """Spawn robots and goals, rebuild the physics; return observations and infos.

        ``options`` may give a scripted layout: ``{"agent_positions": (N, 2), "goal_positions":
        (N, 2)}`` in world units; otherwise starts and goals are sampled from ``np_random``.
        Other option keys are ignored, with one warning per env naming them (a typo would
        otherwise go unnoticed). In a generated scenario a scripted layout gets the
        obstacles that the same seed draws without it. Scripted positions must be finite real
        numbers inside
        the square ``[-b, b]^2``, with ``b = half_size - agent_radius - collision_margin``
        with walls (where random spawns go) and ``b = half_size`` without; at least
        ``agent_radius + collision_margin`` from every obstacle's surface, as random spawns;
        and starts at least ``2 * agent_radius`` apart (robots must not overlap; goals may).
        Otherwise ``ValueError`` names the option, the agent and the rule, and the env is
        left as it was.
        """
        scripted = self._scripted_layout(options)
        if scripted is not None and self.config.contact_response == "respawn":
            raise ValueError("reset options agent_positions / goal_positions (a scripted "
                             "layout) cannot be used with contact_response='respawn': a "
                             "respawn draws new starts and goals from the scenario family; "
                             "use contact_response='none' for scripted layouts")
        rng = self.np_random
        if seed is not None or self._world is None:
            rng, _ = seeding.np_random(seed)
        saved = rng.bit_generator.state
        try:
            episode = self._episode(rng, scripted)
        except ValueError:  # leave the env as it was, its random stream included
            rng.bit_generator.state = saved
            raise
        self.np_random = rng
        cfg = self.config
        n = cfg.n_agents
        world_config = cfg
        if self._scenario.generated:  # this episode's obstacles: physics, LIDAR, maps
            self._discs, self._boxes = episode.discs, episode.boxes
            world_config = dataclasses.replace(
                cfg, disc_obstacles=tuple(map(tuple, self._discs.tolist())),
                box_obstacles=tuple(map(tuple, self._boxes.tolist())))
            self._map_renderer.set_obstacles(self._discs, self._boxes)
        self.goals = episode.goals
        self._world = PhysicsWorld(world_config, episode.starts)
        self._map_renderer.set_goals(self.goals)
        self._goal_distances = self._free_space_distances()
        self._scans: np.ndarray | None = None  # the LIDAR history restarts (copy-padded)
        self._progress_distance: np.ndarray | None = None
        self._episode_layout = episode  # its spawn regions, for respawns
        # each robot's current attempt (updated in place by a respawn), for extra_time
        self._attempt_starts, self._attempt_goals = episode.starts.copy(), self.goals.copy()
        self._tracker = EpisodeTracker(n, cfg.dt, functools.partial(
            _shortest_times, cfg, self._attempt_starts, self._attempt_goals, self._discs,
            self._boxes))
        self._ended = np.zeros(n, dtype=bool)
        self.agents = self.possible_agents[:]
        self._sense()
        self._map: np.ndarray | None = None
        infos = (self._infos(None, False, episode_over=False) if cfg.reset_infos else
            {agent: {} for agent in self.agents})
        if self._window is not None:
            self.render()
        return self._observation_dict(), infos

    def step(self, actions: dict[AgentID, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Advance the simulation by one step of ``dt`` seconds."""
        terms, all_on_goal, truncated = self._advance(self._actions_to_forces(actions))
        agents = self.agents
        observations = self._observation_dict()
        infos = self._infos(terms, truncated, episode_over=all_on_goal or truncated)
        reward_dict = dict(zip(agents, terms.total.tolist(), strict=True))
        if self._ended.any():  # contact_response="respawn": those attempts ended
            terminations = dict(zip(agents, (self._ended | all_on_goal).tolist(), strict=True))
            if truncated:  # terminated wins (Gymnasium): SB3 must not bootstrap them
                for index in np.flatnonzero(self._ended).tolist():
                    infos[agents[index]]["TimeLimit.truncated"] = False
        else:
            terminations = dict.fromkeys(agents, all_on_goal)
        truncations = dict.fromkeys(agents, truncated)
        if all_on_goal or truncated:
            self.agents = []
        if self._window is not None:
            self.render()
        return observations, reward_dict, terminations, truncations, infos

    def step_arrays(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool, bool]:
        """`step` with arrays in and out, for evaluation loops (no per-agent dicts).

        Args:
            actions: (N, 2) real array, row i the action of ``agent_i``; checked and clipped
                as `step` checks each agent's action (a bad array raises ValueError and
                leaves the env unchanged).

        Returns:
            ``(observations, rewards, terminated, truncated)``: the (N, D) float32 array of
            `step`'s observation rows, the (N,) float64 rewards, and the episode's
            termination and truncation flags (shared by all agents). The transition is
            exactly that of ``step(dict(zip(possible_agents, actions)))``; only the infos are
            not built (`episode_summary` gives the team metrics after the last step).
            ``mapf_experiment.sweep`` plays its episodes through it: at N = 100 the dicts
            cost about a third of a step. With ``contact_response="respawn"`` the robots
            whose attempt the step ended are `attempts_ended`.
        """
        self._require_reset("step")
        if not self.agents:
            raise RuntimeError("the episode is over; call reset() before step_arrays()")
        terms, all_on_goal, truncated = self._advance(self._array_to_forces(actions))
        if all_on_goal or truncated:
            self.agents = []
        if self._window is not None:
            self.render()
        return self._observation_array(), terms.total, all_on_goal, truncated

    @property
    def attempts_ended(self) -> np.ndarray:
        """(N,) bool: the robots whose attempt a contact ended at the last step (a copy).

        Always False with ``contact_response="none"``; with "respawn" the robots whose
        ``terminations`` entry the step set True (class docstring, "Contact response").
        """
        self._require_reset("attempts_ended")
        return self._ended.copy()

    def episode_summary(self) -> dict[str, float]:
        """The team metrics of the episode so far (`mapf_env.metrics.EpisodeTracker.summary`).

        After an episode's last step they are the ``metric_<name>`` entries that `step` puts in
        every agent's info (`mapf_env.metrics.episode_metrics` reads them back).
        """
        self._require_reset("episode_summary")
        return self._tracker.summary()

    def _advance(self, forces: np.ndarray) -> tuple[RewardTerms, bool, bool]:
        """Apply the (N, 2) forces for one step; the reward terms, all-on-goal, truncated."""
        cfg = self.config
        previous_distance = self._progress_distance
        self._world.step(forces)
        self._sense()
        if cfg.on_collision == "stop":  # hard contacts: robots in collision end at rest
            self._world.halt(self._in_collision)
        first_arrival = self._on_goal & ~self._tracker.reached
        all_on_goal = bool(self._on_goal.all())
        terms = reward_terms(cfg, previous_distance, self._progress_distance,
                             self._in_collision, first_arrival, all_on_goal, self._near_miss)
        respawn = cfg.contact_response == "respawn"
        if respawn:
            self._ended = self._in_collision.copy()
            if self._ended.any():  # the one-time penalty, carried by the collision term
                terms = dataclasses.replace(terms, collision=terms.collision + np.where(
                    self._ended, cfg.contact_end_reward, 0.0))
        self._tracker.update(terms.total, self._in_collision, self._on_goal, terms)
        self._map = None
        truncated = not all_on_goal and self._tracker.steps >= cfg.max_cycles
        if respawn and self._ended.any() and not (all_on_goal or truncated):
            self._respawn(np.flatnonzero(self._ended))
        return terms, all_on_goal, truncated

    def _respawn(self, robots: np.ndarray) -> None:
        """New attempts for `robots` (k,): new starts and goals, at rest, sensed afresh.

        The new points come from the family's sampler (`mapf_env.scenarios.draw_respawn`,
        from ``np_random``), clear of the other robots' positions and goals. Then the world
        is sensed again, without shifting the LIDAR history (the step's scan of every robot
        is replaced by the one after the move) and with the moved robots' history restarted
        (copy-padded with their first scan, as at reset); the step's collision flags stay
        (they drove the reward and the infos report them).
        """
        others = np.ones(self.config.n_agents, dtype=bool)
        others[robots] = False
        avoid = np.concatenate([self._world.positions[others], self.goals[others]])
        starts, goals = draw_respawn(self.config, self._episode_layout, self.np_random,
                                     len(robots), avoid)
        self._world.respawn(robots, starts)
        self.goals = self.goals.copy()
        self.goals[robots] = goals
        self._attempt_starts[robots] = starts
        self._attempt_goals[robots] = goals
        self._map_renderer.set_goals(self.goals)
        if self._goal_distances is not None:
            self._goal_distances.replace_goals(robots, goals)
        collided = self._in_collision
        self._sense(restarted=robots)
        self._in_collision = collided
        self._tracker.restart(robots)

    # --- views ----------------------------------------------------------------------------
    def state(self) -> np.ndarray:
        """The global map of the current scene, (S, S, 3) uint8 (see class docstring)."""
        self._require_reset("state")
        if self._map is None:
            self._map = self._map_renderer.draw(self._world.positions)
        return self._map.copy()

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """An RGB frame for people in ``rgb_array`` mode; None when ``render_mode`` is None.

        In ``human`` mode the frame goes to the window and the result is None.

        `mode` accepts RLlib's ``ParallelPettingZooEnv.render()``, which passes its own
        ``render_mode`` (None unless set on the wrapper) positionally, although PettingZoo's
        ``render()`` takes no argument. None means the env's ``render_mode``; anything else
        must equal it, since the mode is fixed at construction.

        Raises:
            ValueError: If `mode` is neither None nor the env's ``render_mode``.
        """
        if mode is not None and mode != self.render_mode:
            raise ValueError(f"render({mode!r}) on an env made with render_mode="
                             f"{self.render_mode!r}: the mode is fixed at construction; pass "
                             "render_mode to mapf_env.parallel_env instead")
        if self.render_mode is None:
            gymnasium.logger.warn("render() called with render_mode=None; pass "
                                  "render_mode='rgb_array' to the constructor")
            return None
        self._require_reset("render")
        from mapf_env.frame import draw_frame

        cfg = self.config
        frame = draw_frame(
            resolution=cfg.render_resolution, half_size=cfg.half_size,
            positions=self._world.positions, goals=self.goals, agent_radius=cfg.agent_radius,
            goal_radius=cfg.goal_radius, lidar=self._lidar,
            lidar_directions=self._lidar_directions, on_goal=self._on_goal, walls=cfg.walls,
            disc_obstacles=self._discs, box_obstacles=self._boxes, lidar_range=cfg.lidar_range)
        if self._window is not None:
            self._window.show(frame)
            return None
        return frame

    def close(self) -> None:
        """Close the ``human`` mode's window, if open (nothing else to release)."""
        if self._window is not None:
            self._window.close()

    @property
    def positions(self) -> np.ndarray:
        """(N, 2) robot positions, world units (a copy)."""
        self._require_reset("positions")
        return self._world.positions.copy()

    @property
    def velocities(self) -> np.ndarray:
        """(N, 2) robot velocities, world units per second (a copy)."""
        self._require_reset("velocities")
        return self._world.velocities.copy()

    @property
    def obstacles(self) -> tuple[np.ndarray, np.ndarray]:
        """This episode's (M, 3) discs (x, y, r) and (K, 4) boxes (x0, y0, x1, y1) (copies).

        The static ``disc_obstacles`` / ``box_obstacles`` of the config, or a generated
        family's layout drawn at ``reset``; walls are not included (``config.walls``).
        """
        return self._discs.copy(), self._boxes.copy()

    @property
    def lidar_directions(self) -> np.ndarray:
        """(R, 2) unit vector of each LIDAR ray, world frame."""
        return self._lidar_directions.copy()

    # --- internals ------------------------------------------------------------------------
    def _sense(self, restarted: np.ndarray | None = None) -> None:
        """Recompute LIDAR, distances, on-goal and collision flags from the world arrays.

        `restarted` (k,) indices: a second sensing after a respawn within the same step: the
        newest scan is replaced instead of the history shifted, those robots' history and
        geodesic rows restart (`_respawn`).
        """
        cfg = self.config
        positions = self._world.positions
        pair_i, pair_j = self_pairs(positions, self._neighbour_cutoff)
        lidar = cast_lidar(
            positions, cfg.agent_radius, self._lidar_directions, cfg.lidar_range,
            half_size=cfg.half_size if cfg.walls else None, disc_obstacles=self._discs,
            box_obstacles=self._boxes, pairs=(pair_i, pair_j))
        # near misses from the noise-free readings (the world as it is, not sensor noise)
        self._near_miss = (near_miss_flags(lidar, cfg.near_miss_reading)
            if cfg.near_miss_penalty > 0 else None)
        if cfg.lidar_noise_std > 0:
            lidar = np.clip(lidar + self.np_random.normal(0.0, cfg.lidar_noise_std, lidar.shape),
                            0.0, cfg.lidar_range)
        self._lidar = lidar
        if cfg.lidar_history > 1:  # (k, N, R), newest first; copy-padded at reset
            if self._scans is None:
                self._scans = np.repeat(lidar[None], cfg.lidar_history, axis=0)
            elif restarted is not None:
                self._scans[0] = lidar
                self._scans[:, restarted] = lidar[restarted]
            else:
                self._scans[1:] = self._scans[:-1]  # numpy copies overlapping slices safely
                self._scans[0] = lidar
        self._displacement = self.goals - positions
        squares = self._displacement * self._displacement  # x^2 + y^2: cheaper than np.einsum
        self._distance = np.sqrt(squares[:, 0] + squares[:, 1])
        self._progress_distance = self._geodesic_distance(positions, restarted)
        self._on_goal = self._distance <= cfg.goal_radius
        self._in_collision = collision_flags(positions, pair_i, pair_j,
                                             2 * cfg.agent_radius + cfg.collision_margin)

    def _free_space_distances(self) -> GoalDistances | None:
        """This episode's free-space distances to the goals, for geodesic progress; else None.

        None with ``progress_metric="euclidean"`` and in a layout without obstacles, where
        the free-space path is the straight line (the walls are convex).
        """
        cfg = self.config
        if cfg.progress_metric != "geodesic" or not (len(self._discs) or len(self._boxes)):
            return None
        free = FreeSpace(half_size=cfg.half_size, agent_radius=cfg.agent_radius,
                         walls=cfg.walls, disc_obstacles=self._discs, box_obstacles=self._boxes)
        return GoalDistances(free, self.goals)

    def _geodesic_distance(self, positions: np.ndarray, restarted: np.ndarray | None = None
                           ) -> np.ndarray:
        """The progress distance d of every robot (`NavigationConfig.progress_metric`).

        Geodesic: `GoalDistances.path_distance`. A robot whose start has no free-space path
        to its goal (static obstacles that cut it off) is measured by the straight line for
        the whole episode; one pushed where the grid finds no path keeps its previous
        distance (progress 0) until it is back.
        """
        if self._goal_distances is None:
            return self._distance
        along = self._goal_distances.path_distance(positions)
        found = np.isfinite(along)
        if self._progress_distance is None:  # at reset
            self._geodesic_rows = found
            return np.where(found, along, self._distance)
        if restarted is not None:  # a new attempt: measured as a reset measures it
            self._geodesic_rows[restarted] = found[restarted]
            self._progress_distance = self._progress_distance.copy()
            self._progress_distance[restarted] = np.where(
                found, along, self._distance)[restarted]
        kept = np.where(found, along, self._progress_distance)
        return np.where(self._geodesic_rows, kept, self._distance)

    def _observation_array(self) -> np.ndarray:
        """(N, D) float32 observations, row i that of agent_i (class docstring)."""
        scans = [self._lidar] if self._scans is None else list(self._scans)  # newest first
        parts = [self._displacement, *scans]
        if self.config.observe_velocity:
            parts.append(self._world.velocities)
        if self.config.observe_position:
            parts.append(self._world.positions / self.config.half_size)
        observations = np.concatenate(parts, axis=1, dtype=np.float32)
        if self._divisors is not None:
            observations /= self._divisors
        return observations

    def _observation_dict(self) -> dict[AgentID, np.ndarray]:
        return dict(zip(self.possible_agents, self._observation_array(), strict=True))

    def _infos(self, terms: RewardTerms | None, truncated: bool, episode_over: bool
               ) -> dict[AgentID, dict]:
        """Every agent's info: the same keys at every step, reset included (class docstring).

        `terms` None (at reset) gives zero reward terms. Each info is a copy of `_INFO_TEMPLATE`
        with the step's values set (a C-level dict copy: cheaper than building every key).
        """
        n = self.config.n_agents
        columns = ([np.zeros(n)] * 5 if terms is None else
            [terms.progress, terms.collision, terms.goal, terms.team, terms.near_miss])
        rows = zip(*(column.tolist() for column in columns), self._on_goal.tolist(),
                   self._in_collision.tolist(), strict=True)
        infos = {}
        for agent, (progress, collision, goal, team, near_miss, on_goal, hit) in zip(
                self.possible_agents, rows, strict=True):
            info = _INFO_TEMPLATE.copy()
            info["reward_progress"], info["reward_collision"] = progress, collision
            info["reward_goal"], info["reward_team"] = goal, team
            info["reward_near_miss"] = near_miss
            info["on_goal"], info["in_collision"] = on_goal, hit
            infos[agent] = info
        if truncated:
            for info in infos.values():
                info["TimeLimit.truncated"] = True
        if episode_over:
            for info, entries in zip(infos.values(), self._tracker.info_entries(), strict=True):
                info.update(entries)
        return infos

    def _actions_to_forces(self, actions: dict[AgentID, Any]) -> np.ndarray:
        """Validate the action dict completely, then return clipped forces (N, 2)."""
        self._require_reset("step")
        if not self.agents:
            raise RuntimeError("the episode is over; call reset() before step()")
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict {{agent: (2,) array}}, got "
                             f"{type(actions).__name__}")
        if actions.keys() != self._index.keys():  # one C-level set comparison when all is well
            missing = [a for a in self.agents if a not in actions]
            unknown = [a for a in actions if a not in self._index]
            raise ValueError(f"actions: missing agents {missing[:5]}{'...' * (len(missing) > 5)}"
                             f", unknown agents {unknown[:5]}; expected one (2,) action for "
                             f"each of {len(self.agents)} agents")
        values = [actions[a] for a in self.possible_agents]
        try:
            stacked = np.array(values)
        except (TypeError, ValueError, RuntimeError):  # ragged, not numbers, a grad tensor
            stacked = None
        # One vectorized check on the (N, 2) array; only on failure is each action looked at,
        # to name the first offending agent.
        if (stacked is None or stacked.dtype.kind not in _REAL_KINDS
                or stacked.shape != (self.config.n_agents, 2) or not np.isfinite(stacked).all()):
            raise self._action_error(values)
        return self._clipped_forces(stacked)

    def _array_to_forces(self, actions: Any) -> np.ndarray:
        """`_actions_to_forces` for an (N, 2) array of actions, row i that of agent_i."""
        try:
            stacked = np.array(actions)  # a copy: never the caller's array
        except (TypeError, ValueError):
            stacked = None
        n = self.config.n_agents
        if (stacked is None or stacked.dtype.kind not in _REAL_KINDS
                or stacked.shape != (n, 2) or not np.isfinite(stacked).all()):
            if stacked is not None and stacked.ndim >= 1 and len(stacked) == n:
                raise self._action_error(list(stacked))  # names the first bad row's agent
            shape = None if stacked is None else stacked.shape
            raise ValueError(f"actions must be an ({n}, 2) array, row i the action of agent_i"
                             f" (2 finite real numbers), got shape {shape}")
        return self._clipped_forces(stacked)

    def _clipped_forces(self, stacked: np.ndarray) -> np.ndarray:
        """Forces (N, 2) float64 of the checked action array `stacked` (modified in place)."""
        stacked = stacked.astype(np.float64, copy=False)  # np.array made it: never the caller's
        np.maximum(stacked, -1.0, out=stacked)  # clip in place (np.clip's wrapper is slower)
        np.minimum(stacked, 1.0, out=stacked)
        stacked *= self.config.force_multiplier
        return stacked

    def check_action(self, agent: AgentID, action: Any) -> None:
        """Raise ``ValueError`` naming `agent` unless `action` is a valid action for it.

        The check ``step`` applies to every action (see the class docstring), for one agent;
        the AEC view calls it before it buffers an agent's action.
        """
        self._check_agent(agent)
        problem = _action_problem(action)
        if problem is not None:
            raise ValueError(f"action of {agent} {_ACTION_RULE}; {problem}")

    def _action_error(self, values: list[Any]) -> ValueError:
        """The error for a batch of actions that failed the vectorized check (slow path)."""
        bad = [(agent, problem) for agent, value in zip(self.possible_agents, values, strict=True)
               if (problem := _action_problem(value)) is not None]
        if not bad:  # not expected: the batch failed, so some action should; stay truthful
            return ValueError(f"actions {_ACTION_RULE}; together they do not stack into a "
                              f"finite ({self.config.n_agents}, 2) array of numbers")
        agent, problem = bad[0]
        others = f" (and {len(bad) - 1} more agents)" if len(bad) > 1 else ""
        return ValueError(f"action of {agent} {_ACTION_RULE}; {problem}{others}")

    def _scripted_layout(self, options: dict | None) -> tuple[np.ndarray, np.ndarray] | None:
        """Start and goal positions given in ``reset(options=...)``, validated, or None."""
        keys = ("agent_positions", "goal_positions")
        given = [key for key in keys if key in (options or {})]
        unknown = sorted(str(key) for key in (options or {}) if key not in keys)
        if unknown and not self._warned_reset_options.issuperset(unknown):
            # ignored, as Gymnasium and PettingZoo expect; but a typo must not go unnoticed
            self._warned_reset_options.update(unknown)
            warnings.warn(f"reset options {unknown} are ignored: navigation_v0 reads only "
                          f"{list(keys)}", UserWarning, stacklevel=3)
        if not given:
            return None
        if len(given) == 1:
            raise ValueError(f"reset options give {given[0]} without "
                             f"{(set(keys) - set(given)).pop()}; a scripted layout needs both")
        starts, goals = (self._scripted_positions(key, options[key]) for key in keys)
        radius = self.config.agent_radius
        i, j = self_pairs(starts, 2.0 * radius)  # starts closer than 2 r overlap
        if len(i):
            first = int(np.argmin(np.minimum(i, j) * len(starts) + np.maximum(i, j)))
            a, b = sorted((int(i[first]), int(j[first])))
            gap = float(np.hypot(*(starts[a] - starts[b])))
            raise ValueError(f"reset option agent_positions: agent_{a} and agent_{b} start "
                             f"{gap:.6g} apart, closer than 2 * agent_radius = {2 * radius:g}: "
                             "robots must not overlap")
        return starts, goals

    def _scripted_positions(self, key: str, value: Any) -> np.ndarray:
        """One (N, 2) array of scripted positions, validated (see `reset`), as float64."""
        cfg = self.config
        n = cfg.n_agents
        try:
            array = np.asarray(value)
        except (TypeError, ValueError) as error:  # e.g. ragged rows
            raise ValueError(f"reset option {key} must be a ({n}, 2) array of numbers; numpy "
                             f"cannot make an array of it (rows of different lengths?)"
                             ) from error
        if array.dtype.kind not in _REAL_KINDS:
            raise ValueError(f"reset option {key} must be a ({n}, 2) array of real numbers, "
                             f"got dtype {array.dtype}")
        if array.shape != (n, 2):
            raise ValueError(f"reset option {key} must have shape ({n}, 2), got shape "
                             f"{array.shape}")
        array = array.astype(np.float64)  # a copy, never the caller's array
        # One vectorized test per rule; the offending row is looked up only on failure.
        finite = np.isfinite(array).all(axis=1)
        if not finite.all():
            row = int(np.argmin(finite))
            raise ValueError(f"reset option {key} must be finite; row {row} (agent_{row}) is "
                             f"{array[row].tolist()}")
        bound = cfg.spawn_half_size if cfg.walls else cfg.half_size
        inside = np.abs(array).max(axis=1) <= bound
        if not inside.all():
            row = int(np.argmin(inside))
            where = ("inside the walls, clear of them by agent_radius + collision_margin"
                     if cfg.walls else "the world square; without walls scripted positions "
                     "are bounded by it so that distances and rewards stay finite")
            raise ValueError(f"reset option {key}: row {row} (agent_{row}) is "
                             f"{array[row].tolist()}, outside [-{bound:g}, {bound:g}]^2 "
                             f"({where})")
        return array

    def _episode(self, rng: np.random.Generator,
                 scripted: tuple[np.ndarray, np.ndarray] | None) -> Episode:
        """The episode's obstacles, starts and goals: drawn by the scenario, or scripted.

        A scripted layout in a generated scenario gets the obstacles the same seed would draw
        without it, and is checked against them.
        """
        if scripted is not None and not self._scenario.generated:
            episode = Episode(self._discs, self._boxes, *scripted)
        else:
            episode = draw_episode(self.config, rng)
            if scripted is None:
                return episode
            episode = Episode(episode.discs, episode.boxes, *scripted)
        clearance = self.config.agent_radius + self.config.collision_margin
        for key, array in zip(("agent_positions", "goal_positions"), scripted, strict=True):
            clear = clear_of_obstacles(array, clearance, episode.discs, episode.boxes)
            if not clear.all():
                row = int(np.argmin(clear))
                raise ValueError(f"reset option {key}: row {row} (agent_{row}) at "
                                 f"{array[row].tolist()} is inside an obstacle or closer than "
                                 f"agent_radius + collision_margin = {clearance:g} to one")
        return episode

    def _check_agent(self, agent: AgentID) -> None:
        if agent not in self._index:
            raise KeyError(f"unknown agent {agent!r}; agents are agent_0..agent_"
                           f"{self.config.n_agents - 1}")

    def _require_reset(self, what: str) -> None:
        if self._world is None:
            raise RuntimeError(f"call reset() before {what}()")


_REAL_KINDS = "biuf"
"""numpy dtype kinds accepted as actions and positions: bool, (unsigned) integers and floats,
which gymnasium's Box(float32) also contains; not complex, strings or objects. (A bool array
stacked with float actions becomes floats, so rejecting bools would need a per-agent look.)"""
_ACTION_RULE = "must be 2 finite real numbers (Fx, Fy), clipped to [-1, 1]"


def _action_problem(action: Any) -> str | None:
    """What is wrong with one agent's action, as "got ..." text; None when it is valid."""
    if action is None:
        return "got None"
    if getattr(action, "requires_grad", False) is True:  # numpy cannot read it (torch)
        return ("got a tensor that requires grad; pass action.detach() (e.g. "
                "policy(obs).detach().numpy())")
    try:
        array = np.asarray(action)
    except (TypeError, ValueError, RuntimeError):
        return f"got {_short_repr(action)}, which is not an array of numbers"
    if array.dtype.kind not in _REAL_KINDS:
        return f"got dtype {array.dtype} ({_short_repr(action)})"
    if array.shape != (2,):
        return f"got shape {array.shape}"
    if not np.isfinite(array).all():
        return f"got {array.tolist()} (NaN or inf)"
    return None


def _short_repr(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _observation_space(cfg: NavigationConfig) -> gymnasium.spaces.Box:
    """The per-robot observation Box described in the env docstring."""
    reach = 2.0 * cfg.half_size if cfg.walls else np.inf  # without walls robots may wander
    scans = cfg.lidar_history * cfg.n_lidar_rays
    low: list[float] = [-reach, -reach] + [0.0] * scans
    high = [reach, reach] + [cfg.lidar_range] * scans
    if cfg.observe_velocity:
        low += [-np.inf, -np.inf]
        high += [np.inf, np.inf]
    if cfg.observe_position:  # the containment guarantee keeps every centre inside the walls
        edge = 1.0 if cfg.walls else np.inf
        low += [-edge, -edge]
        high += [edge, edge]
    divisors = observation_divisors(cfg)  # all 1 in world units
    return gymnasium.spaces.Box((np.array(low) / divisors).astype(np.float32),
                                (np.array(high) / divisors).astype(np.float32), dtype=np.float32)


def _shortest_times(cfg: NavigationConfig, starts: np.ndarray, goals: np.ndarray,
                    discs: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Per robot, the fewest seconds to reach its goal (`mapf_env.metrics`' extra time).

    Its path (straight, or the free-space shortest path where the layout has obstacles) less
    the goal radius, at the top speed: a full force on both axes (``sqrt(2)`` times the
    terminal speed along one), which no robot ever exceeds.
    """
    lengths = path_lengths(starts, goals, half_size=cfg.half_size,
                           agent_radius=cfg.agent_radius, walls=cfg.walls, discs=discs,
                           boxes=boxes)
    top_speed = np.sqrt(2.0) * VelocityModel.of(cfg).terminal_speed
    return np.maximum(lengths - cfg.goal_radius, 0.0) / top_speed
