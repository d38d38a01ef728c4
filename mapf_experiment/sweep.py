"""The generalization sweep: one controller, many numbers of agents, many episodes each.

`evaluate_sweep` plays ``episodes`` episodes for every N in ``agent_counts`` and returns one
row per episode::

    {"controller": name, "n_agents": N, "episode": i, "seed": s, **metrics, **extra}

with the env's own end-of-episode team metrics (`NavigationEnv.episode_summary`, the
``metric_<name>`` entries of every agent's last info).

**Seeds.** Episode i with N agents is ``reset(seed=episode_seed(seed, N, i))`` =
``seed + N·1_000_000 + i``, so every (N, i) has its own scene and the same seed gives the same
sweep. `EVAL_SEED` = 10⁹ keeps evaluation apart from training: `sb3_ext.training` resets scene k
of a run with seed ``config.seed + k`` (``config.seed + num_timesteps + k`` after a resume)
and later episodes continue those generators, so a run only ever seeds resets with the small
integers of `training_seed_range`. `check_disjoint` raises if a run's range could meet the
sweep's (`evaluate_sweep` calls it for controllers that know their run).

**Lockstep batches.** The episodes of one N are split into ``ceil(episodes / batch_scenes)``
batches of near-equal size (at most ``batch_scenes``), played one batch at a time: every
scene of a batch has its own env (one env per slot, reused across batches), the controller
acts once per step for all of them (one encoder call and one actor forward for a trained
actor), and each scene is stepped until its own episode ends (termination or truncation,
shared by all its agents), after which it is no longer stepped; its final map stays available
to the controller (the "shuffled" ablation's pool). A scene's episode depends only on its
seed for the random, heuristic, IPPO, MAPPO and "zeros" controllers, so the results do not
depend on ``batch_scenes`` (for "real", up to the encoder's float rounding across batch
sizes); "shuffled" pairs scenes within a batch by design. Scenes are stepped through
``NavigationEnv.step_arrays``, ``step``'s transition with arrays instead of per-agent dicts
(a third of a step's cost at N = 100), so the rows are those of the PettingZoo API.

**Checks before any episode.** Every N is built and spawned once (``reset`` of its first
episode): a too-large N raises ValueError naming it (``mapf_env`` refuses it either when the
env is built, above the densest-packing bound, or at reset, when sampling cannot place the
2N points). Spawning is random, so near that limit a later episode can still fail; that
raises the same error naming the seed. The controller checks every env (observation and map
size of a trained actor) and its first batch (e.g. "shuffled" needs >= 2 scenes).

**Videos.** Episodes whose index is in ``video_episodes`` (for every N) are rendered
(``render_mode="rgb_array"``; rendering does not change an episode) and written to
``video_dir/<name>_n<N>_ep<i>.mp4`` with ``mapf_env.video.write_video``, or ``.gif`` when
OpenCV cannot write mp4 here.
"""

from __future__ import annotations

import math
import os
import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import mapf_env
from mapf_env.metrics import SUMMARY_METRICS
from mapf_env.navigation import NavigationEnv
from mapf_env.video import write_video
from mapf_experiment.batch_controller import Controller

if TYPE_CHECKING:
    from sb3_ext.config import PPOConfig

EVAL_SEED = 1_000_000_000
SEED_STRIDE = 1_000_000  # seeds per number of agents: episodes must stay below it
AGENT_COUNTS = (20, 40, 60, 80, 100)
ROW_KEYS = ("controller", "n_agents", "episode", "seed")
METRIC_KEYS = SUMMARY_METRICS


def episode_seed(seed: int, n_agents: int, episode: int) -> int:
    """The reset seed of episode `episode` with `n_agents` robots: seed + N·10⁶ + episode."""
    if not 0 <= episode < SEED_STRIDE:
        raise ValueError(f"episode must be in [0, {SEED_STRIDE}), got {episode}")
    return seed + n_agents * SEED_STRIDE + episode


def evaluation_seed_range(seed: int, agent_counts: Iterable[int], episodes: int) -> range:
    """A range holding every reset seed of a sweep (from its smallest to its largest)."""
    counts = list(agent_counts)
    return range(episode_seed(seed, min(counts), 0),
                 episode_seed(seed, max(counts), episodes - 1) + 1)


def training_seed_range(config: PPOConfig, resumed_steps: Iterable[int] = ()) -> range:
    """A range holding every reset seed a run of `sb3_ext.training` can have used.

    Scene k's first reset has seed ``config.seed + k``; a resume from s steps resets scene k
    with ``config.seed + s + k``; a resume that trains starts below ``total_steps``.
    `resumed_steps` are config.json's "resumes" step counts (they matter when a later resume
    lowered ``total_steps``).
    """
    last_offset = max([config.total_steps, *resumed_steps])
    return range(config.seed, config.seed + last_offset + config.n_envs)


def check_disjoint(run_config: PPOConfig, seed: int = EVAL_SEED,
                   agent_counts: Iterable[int] = AGENT_COUNTS, episodes: int = 128, *,
                   resumed_steps: Iterable[int] = ()) -> None:
    """ValueError if a sweep's seeds could repeat a training scene of the run."""
    train = training_seed_range(run_config, resumed_steps)
    evaluation = evaluation_seed_range(seed, agent_counts, episodes)
    if train.start < evaluation.stop and evaluation.start < train.stop:
        raise ValueError(f"evaluation seeds [{evaluation.start}, {evaluation.stop}) overlap the "
                         f"run's training seeds [{train.start}, {train.stop}) (config.seed="
                         f"{run_config.seed}, total_steps={run_config.total_steps}); use "
                         f"seed=EVAL_SEED ({EVAL_SEED}) or another seed outside that range")


def evaluate_sweep(controller: Controller, agent_counts: Sequence[int] = AGENT_COUNTS,
                   episodes: int = 128, *, seed: int = EVAL_SEED,
                   env_options: dict[str, Any] | None = None, batch_scenes: int = 8,
                   video_dir: str | os.PathLike | None = None,
                   video_episodes: Iterable[int] = (),
                   extra: dict[str, Any] | None = None,
                   progress: Callable[[int, int, float], None] | None = None
                   ) -> list[dict[str, Any]]:
    """Play `episodes` episodes per N in `agent_counts`; one row per episode (module docs).

    Args:
        controller: a `mapf_experiment.batch_controller.Controller`.
        agent_counts: the numbers of robots, distinct ints >= 1.
        episodes: episodes per N, in [1, 10⁶).
        seed: base seed (see `episode_seed`); keep the default to stay clear of training.
        env_options: ``mapf_env.parallel_env`` options except ``n_agents``.
        batch_scenes: scenes played in lockstep, >= 1 (speed only, see the module docs).
        video_dir: folder for the videos (created if needed); required with video_episodes.
        video_episodes: episode indices, each in [0, episodes), to record for every N.
        extra: more columns for every row (e.g. ``{"train_seed": 0, "h_mode": "zeros"}``);
            they may not reuse a row's own keys.
        progress: called after each batch as ``progress(N, episodes done at N, seconds since
            N started)`` (the last call of an N has all `episodes` done); None: silent.

    Rows come ordered by N (as given), then by episode. Raises ValueError on bad input and,
    before any episode runs, when an N cannot be spawned or the controller does not fit the
    env (see the module docs).
    """
    video_episodes = tuple(video_episodes)
    options = _env_options(env_options, bool(video_episodes))
    plan = _SweepPlan.of(agent_counts, episodes, seed, batch_scenes, video_dir, video_episodes,
                    extra)
    first_envs = _check_before_running(controller, plan, options)
    rows: list[dict[str, Any]] = []
    for n_agents in plan.agent_counts:
        envs = [first_envs.pop(n_agents)]
        envs += [_build_env(n_agents, options) for _ in range(plan.slots - 1)]
        started, done = time.perf_counter(), 0
        for batch in plan.batches:
            rows += _play_batch(controller, envs, n_agents, batch, plan)
            done += len(batch)
            if progress is not None:
                progress(n_agents, done, time.perf_counter() - started)
        for env in envs:
            env.close()
    return rows


@dataclass(frozen=True)
class _SweepPlan:
    """The validated sweep: which N, which episodes in which batches, what to record."""

    agent_counts: tuple[int, ...]
    episodes: int
    seed: int
    batches: tuple[tuple[int, ...], ...]
    video_dir: Path | None
    video_episodes: frozenset[int]
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def slots(self) -> int:
        """Scenes of the largest batch: the number of envs per N."""
        return max(len(batch) for batch in self.batches)

    @classmethod
    def of(cls, agent_counts: Sequence[int], episodes: int, seed: int, batch_scenes: int,
           video_dir: str | os.PathLike | None, video_episodes: Iterable[int],
           extra: dict[str, Any] | None) -> _SweepPlan:
        counts = tuple(agent_counts) if not isinstance(agent_counts, int | str) else ()
        if not counts or not all(_is_int(n) and n >= 1 for n in counts):
            raise ValueError(f"agent_counts must be a non-empty sequence of ints >= 1, got "
                             f"{agent_counts!r}")
        if len(set(counts)) != len(counts):
            raise ValueError(f"agent_counts must be distinct, got {agent_counts!r}")
        for name, value, low, high in (("episodes", episodes, 1, SEED_STRIDE - 1),
                                       ("batch_scenes", batch_scenes, 1, None),
                                       ("seed", seed, 0, None)):
            if not _is_int(value) or value < low or (high is not None and value > high):
                allowed = f"[{low}, {high}]" if high is not None else f">= {low}"
                raise ValueError(f"{name} must be an int {allowed}, got {value!r}")
        videos = frozenset(video_episodes)
        if not all(_is_int(i) and 0 <= i < episodes for i in videos):
            raise ValueError(f"video_episodes must be episode indices in [0, {episodes}), got "
                             f"{sorted(videos, key=repr)!r}")
        if videos and video_dir is None:
            raise ValueError("video_episodes needs video_dir (the folder for the videos)")
        extra = dict(extra or {})
        clash = sorted(set(extra) & {*ROW_KEYS, *METRIC_KEYS})
        if clash:
            raise ValueError(f"extra must not reuse the row keys {clash}; a row already has "
                             f"{[*ROW_KEYS, *METRIC_KEYS]}")
        n_batches = math.ceil(episodes / batch_scenes)
        batches = tuple(tuple(int(i) for i in part)
                        for part in np.array_split(np.arange(episodes), n_batches))
        return cls(tuple(int(n) for n in counts), int(episodes), int(seed), batches,
                   None if video_dir is None else Path(video_dir),
                   frozenset(int(i) for i in videos), extra)


def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _env_options(env_options: dict[str, Any] | None, record: bool) -> dict[str, Any]:
    options = dict(env_options or {})
    if "n_agents" in options:
        raise ValueError("env_options must not set n_agents: give agent_counts instead")
    if record:
        if options.get("render_mode", "rgb_array") != "rgb_array":
            raise ValueError(f"video_episodes need render_mode='rgb_array', env_options has "
                             f"{options['render_mode']!r}")
        options["render_mode"] = "rgb_array"
    return options


def _build_env(n_agents: int, options: dict[str, Any]) -> NavigationEnv:
    try:
        return mapf_env.parallel_env(n_agents=n_agents, **options)
    except ValueError as error:
        raise ValueError(f"cannot evaluate n_agents={n_agents} with env_options {options}: "
                         f"{error}") from error


def _reset(env: NavigationEnv, seed: int) -> np.ndarray:
    """(N, D) observations after ``reset(seed)``; a failed spawn names N and the seed."""
    try:
        observations, _ = env.reset(seed=seed)
    except ValueError as error:
        raise ValueError(f"n_agents={env.config.n_agents} cannot be spawned (episode seed "
                         f"{seed}): {error}") from error
    return _stack(env, observations)


def _stack(env: NavigationEnv, observations: dict[str, np.ndarray]) -> np.ndarray:
    return np.stack([observations[agent] for agent in env.possible_agents])


def _check_before_running(controller: Controller, plan: _SweepPlan, options: dict[str, Any]
                          ) -> dict[int, NavigationEnv]:
    """Every check that can fail before an episode; the first env of every N (reset once)."""
    if not isinstance(controller, Controller):
        raise ValueError(f"controller must be a mapf_experiment.batch_controller.Controller (name, "
                         f"needs_maps, check_env, start, act), got {type(controller).__name__}")
    run_config = getattr(controller, "run_config", None)
    if run_config is not None:
        check_disjoint(run_config, plan.seed, plan.agent_counts, plan.episodes,
                       resumed_steps=getattr(controller, "resumed_steps", ()))
    envs = {}
    for n_agents in plan.agent_counts:
        env = _build_env(n_agents, options)
        _reset(env, episode_seed(plan.seed, n_agents, 0))
        controller.check_env(env)
        envs[n_agents] = env
    smallest = min(plan.batches, key=len)
    try:
        controller.start([episode_seed(plan.seed, plan.agent_counts[0], i) for i in smallest])
    except ValueError as error:
        raise ValueError(f"{error} (episodes={plan.episodes} in batches of up to "
                         f"{plan.slots} scenes gives a batch of {len(smallest)})") from error
    if plan.video_dir is not None and plan.video_episodes:
        plan.video_dir.mkdir(parents=True, exist_ok=True)
    return envs


class _Scene:
    """One episode being played in a batch slot: its env, observations, end and frames."""

    def __init__(self, env: NavigationEnv, episode: int, seed: int, record: bool) -> None:
        self.env, self.episode, self.seed = env, episode, seed
        self.observations: np.ndarray | None = _reset(env, seed)
        self.metrics: dict[str, float] | None = None
        self.frames: list[np.ndarray] | None = [env.render()] if record else None

    def step(self, actions: np.ndarray | None, controller_name: str) -> None:
        """One env step with `actions`; records the metrics when the episode ends.

        Through the env's array form of ``step`` (``NavigationEnv.step_arrays``, the same
        transition without the per-agent dicts).
        """
        if actions is None:
            raise ValueError(f"controller {controller_name!r} returned no actions for the "
                             f"playing scene of episode seed {self.seed}")
        observations, _, terminated, truncated = self.env.step_arrays(actions)
        if self.frames is not None:
            self.frames.append(self.env.render())
        if terminated or truncated:
            self.metrics = self.env.episode_summary()  # the metric_<name> of the last infos
            self.observations = None
        else:
            self.observations = observations


def _play_batch(controller: Controller, envs: list[NavigationEnv], n_agents: int,
                batch: tuple[int, ...], plan: _SweepPlan) -> list[dict[str, Any]]:
    """Play the episodes of `batch` in lockstep, one env slot each; their rows."""
    seeds = [episode_seed(plan.seed, n_agents, i) for i in batch]
    controller.start(seeds)
    scenes = [_Scene(env, i, s, i in plan.video_episodes)
              for env, i, s in zip(envs[:len(batch)], batch, seeds, strict=True)]
    maps = np.stack([s.env.state() for s in scenes]) if controller.needs_maps else None
    reads_envs = getattr(controller, "needs_envs", False)
    while any(scene.metrics is None for scene in scenes):
        observations = [scene.observations for scene in scenes]
        if reads_envs:  # a privileged reference: the playing scenes' envs (their true state)
            actions = controller.act(observations, maps, envs=[
                None if scene.metrics is not None else scene.env for scene in scenes])
        else:
            actions = controller.act(observations, maps)
        if len(actions) != len(scenes):
            raise ValueError(f"controller {controller.name!r} returned {len(actions)} action "
                             f"arrays for {len(scenes)} scenes")
        for k, scene in enumerate(scenes):
            if scene.metrics is not None:
                continue
            scene.step(actions[k], controller.name)
            if maps is not None:  # a finished scene's final map stays in the pool
                maps[k] = scene.env.state()
    for scene in scenes:
        if scene.frames is not None and plan.video_dir is not None:
            _write_video(scene.frames, plan.video_dir, controller.name, n_agents, scene.episode)
    return [{"controller": controller.name, "n_agents": n_agents, "episode": scene.episode,
             "seed": scene.seed, **scene.metrics, **plan.extra} for scene in scenes]


def video_path(video_dir: str | os.PathLike, name: str, n_agents: int, episode: int,
               suffix: str = ".mp4") -> Path:
    """``video_dir/<name>_n<N>_ep<i><suffix>``, the name's unsafe characters replaced by _."""
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", name)
    return Path(video_dir) / f"{safe}_n{n_agents}_ep{episode}{suffix}"


def _write_video(frames: list[np.ndarray], video_dir: Path, name: str, n_agents: int,
                 episode: int) -> Path:
    """The episode's frames as .mp4, or as .gif when OpenCV cannot write mp4 here."""
    fps = NavigationEnv.metadata["render_fps"]
    try:
        return write_video(frames, video_path(video_dir, name, n_agents, episode), fps=fps)
    except OSError:
        return write_video(frames, video_path(video_dir, name, n_agents, episode, ".gif"),
                           fps=fps)
