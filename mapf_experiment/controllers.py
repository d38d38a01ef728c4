"""Who acts in an evaluation: random forces, the heuristic, or a trained actor, for B scenes.

`mapf_experiment.sweep` plays B scenes (episodes) in lockstep so that a trained actor and the
world model's encoder run once per step for all of them. A `Controller`
(`mapf_experiment.batch_controller`) therefore acts for a whole batch of scenes at once:

- ``start(episode_seeds)`` announces a new batch of B = ``len(episode_seeds)`` episodes
  (scene k plays the episode of ``episode_seeds[k]``);
- ``act(observations, maps)`` takes, for every scene k of the batch, its (N, D) local
  observations, or None once scene k's episode is over (it is no longer stepped), and, when
  ``needs_maps``, the (B, S, S, 3) uint8 global maps of all B scenes (``env.state()``; a
  finished scene keeps its final map). It returns one (N, 2) action array in [-1, 1] per
  scene, None for the finished ones;
- ``check_env(env)`` raises ValueError when the controller cannot act in that env (another
  LIDAR, another observation size or map size), before any episode is played;
- optionally ``needs_envs = True``: ``act`` then also gets ``envs=``, the env of every scene
  (None once its episode is over), for privileged references that read the true state
  (`mapf_experiment.reference_controllers.OrcaBatchController`); policies never do.

Implementations: `RandomBatchController`, `HeuristicBatchController` (the batch form of
`mapf_env.HeuristicController`), `TrainedBatchController` (with the world-model ablations
"zeros" and "shuffled", `H_MODES`), the classical references of
`mapf_experiment.reference_controllers` (ORCA privileged and sensor-only, any controller +
the safety filter), and `controller_from_spec` to pick one by name or by run folder.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mapf_env.config import NavigationConfig
from mapf_env.heuristic import HeuristicController
from mapf_env.navigation import NavigationEnv
from mapf_experiment import reference_controllers as references
from mapf_experiment.batch_controller import (
    H_MODES,
    Actions,
    Controller,
    check_batch,
    checked_name,
)
from mapf_experiment.labels import default_trained_name

if TYPE_CHECKING:  # trained actors need the rl extra; random and heuristic need mapf_env only
    from sb3_ext.config import PPOConfig
    from sb3_ext.evaluate import ActorPolicy

def _active(observations: Sequence[np.ndarray | None]) -> list[int]:
    """Indices of the scenes still playing (observation not None)."""
    return [k for k, obs in enumerate(observations) if obs is not None]


def _scatter(n_scenes: int, active: list[int], blocks: Sequence[np.ndarray]) -> Actions:
    """A per-scene list with `blocks` at the `active` positions and None elsewhere."""
    out: Actions = [None] * n_scenes
    for k, block in zip(active, blocks, strict=True):
        out[k] = block
    return out


def _split_rows(rows: np.ndarray, counts: Sequence[int]) -> list[np.ndarray]:
    """`rows` cut into consecutive blocks of `counts` rows."""
    return np.split(rows, np.cumsum(counts)[:-1])


class RandomBatchController:
    """Uniform random forces in [-1, 1]^2, one generator per episode.

    Scene k's actions come from ``np.random.default_rng(episode_seeds[k])``, drawn exactly as
    ``mapf_env.rollout.random_policy`` draws them (one ``uniform(-1, 1, (N, 2))`` per step),
    so an episode is the same whatever the batch it is played in, and equals
    ``run_episode(env, random_policy(np.random.default_rng(seed)), seed)``. The actions are
    those float64 draws unchanged (a float32 cast would change the episode).
    """

    needs_maps = False

    def __init__(self, name: str = "random") -> None:
        self.name = checked_name(name)
        self._rngs: list[np.random.Generator] = []

    def check_env(self, env: NavigationEnv) -> None:
        """Random forces act in any env."""

    def start(self, episode_seeds: Sequence[int]) -> None:
        """One fresh generator per episode, seeded with its episode seed."""
        self._rngs = [np.random.default_rng(int(seed)) for seed in episode_seeds]

    def act(self, observations: Sequence[np.ndarray | None], maps: np.ndarray | None = None
            ) -> Actions:
        """(N, 2) float64 uniform forces for every playing scene."""
        check_batch(self.name, observations, len(self._rngs))
        return [None if obs is None else rng.uniform(-1.0, 1.0, size=(len(obs), 2))
                for rng, obs in zip(self._rngs, observations, strict=True)]


class HeuristicBatchController:
    """`mapf_env.heuristic.HeuristicController` (goal attraction + LIDAR repulsion) on B scenes.

    Args:
        config_or_options: the `NavigationConfig` of the envs it will act in, or their
            ``parallel_env`` options (a dict; ``n_agents`` and ``render_mode`` are ignored).
            Only the LIDAR (``n_lidar_rays``, ``lidar_range``) matters; `check_env` refuses an
            env with another LIDAR.
        name: the controller's name in the results.
        gain, repulsion: the heuristic's parameters.

    All playing scenes' observations go through one ``act_batch`` call per step; the
    heuristic is row-wise, so a scene's actions do not depend on the other scenes.
    """

    needs_maps = False

    def __init__(self, config_or_options: NavigationConfig | Mapping[str, Any] | None = None,
                 name: str = "heuristic", *, gain: float = 8.0, repulsion: float = 1.0) -> None:
        self.config = _navigation_config(config_or_options)
        self.name = checked_name(name)
        self.heuristic = HeuristicController(self.config, gain=gain, repulsion=repulsion)
        self._n_scenes = 0

    def check_env(self, env: NavigationEnv) -> None:
        """ValueError if `env`'s LIDAR differs from the one the heuristic reads."""
        mine = (self.config.n_lidar_rays, self.config.lidar_range)
        theirs = (env.config.n_lidar_rays, env.config.lidar_range)
        if mine != theirs:
            raise ValueError(f"controller {self.name!r} reads n_lidar_rays, lidar_range = "
                             f"{mine}, the env has {theirs}: build it from the env's options")

    def start(self, episode_seeds: Sequence[int]) -> None:
        """The heuristic is deterministic: only the batch size is kept."""
        self._n_scenes = len(episode_seeds)

    def act(self, observations: Sequence[np.ndarray | None], maps: np.ndarray | None = None
            ) -> Actions:
        """(N, 2) float32 heuristic forces for every playing scene (one act_batch call)."""
        check_batch(self.name, observations, self._n_scenes)
        active = _active(observations)
        if not active:
            return [None] * len(observations)
        blocks = [observations[k] for k in active]
        actions = self.heuristic.act_batch(np.concatenate(blocks))
        return _scatter(len(observations), active,
                        _split_rows(actions, [len(b) for b in blocks]))


def _navigation_config(config_or_options: NavigationConfig | Mapping[str, Any] | None
                       ) -> NavigationConfig:
    if isinstance(config_or_options, NavigationConfig):
        return config_or_options
    if config_or_options is None:
        return NavigationConfig()
    if not isinstance(config_or_options, Mapping):
        raise ValueError(f"config_or_options must be a NavigationConfig or a dict of env "
                         f"options, got {type(config_or_options).__name__}")
    options = {k: v for k, v in config_or_options.items()
               if k not in ("n_agents", "render_mode")}
    return NavigationConfig.from_options(**options)


class TrainedBatchController:
    """A trained actor (`sb3_ext.evaluate.ActorPolicy`) on B scenes, with world-model ablations.

    Args:
        actor: the deterministic actor (e.g. ``sb3_ext.loading.load_actor(run).actor``).
        name: the controller's name in the results.
        h_mode: what a "wm-mappo" actor gets as h (the ablations of the world model):
            "real": h of the scene's own current map; "zeros": h = 0, no encoder call (with
            the default h normalization, ``sb3_ext.latent_normalization``, 0 is the mean h of
            random-policy scenes: an h that carries no information about this scene);
            "shuffled": scene k gets the h of scene (k + 1) mod B's current map (a real scene
            of the same distribution, just not its own; needs B >= 2). A "wm-local" actor's
            f follows its h: 0 with "zeros", sampled at the robot's own position on scene
            (k + 1) mod B's map with "shuffled". IPPO and MAPPO actors have no h and accept
            only "real".
        run_config: the `sb3_ext.config.PPOConfig` the actor was trained with, if known:
            `mapf_experiment.sweep.evaluate_sweep` then checks that its evaluation seeds are
            disjoint from the run's training seeds (`mapf_experiment.sweep.check_disjoint`).
        resumed_steps: the step counts the run was resumed from (config.json's "resumes"),
            which shift its training seeds.
        float64: run the actor in double precision, rounding to float32 at the end
            (`ActorPolicy.act_inputs`), so that a scene's actions do not depend on how many
            scenes share the forward; False gives the plain float32 forward of training.
        torch_threads: torch's intra-op threads while it acts (restored after each call);
            None leaves torch's setting. One by default: these forwards are small (a few
            thousand rows, ~2 ms at N = 100 with 16 scenes), and OpenMP's spinning threads
            made them up to 30x slower on a machine whose cores are busy (2 threads on 2
            shared cores: 78 ms instead of 2.5 ms per forward), the sweep's main cost.

    Per step: one encoder call (`MapToLatent.encode_maps`) on the maps the playing scenes
    need, one actor forward on all their agents' ``[local | h]`` rows; the actions are the
    deterministic ``tanh(mean)``. In "real" and "zeros" modes a scene's actions depend only on
    that scene (up to the encoder's float rounding across batch sizes, about 1e-7, in "real").
    """

    def __init__(self, actor: ActorPolicy, name: str, h_mode: str = "real", *,
                 run_config: PPOConfig | None = None, resumed_steps: Sequence[int] = (),
                 float64: bool = True, torch_threads: int | None = 1) -> None:
        from sb3_ext.evaluate import ActorPolicy  # the rl extra, needed by any trained actor

        if not isinstance(actor, ActorPolicy):
            raise ValueError(f"actor must be an sb3_ext.evaluate.ActorPolicy (e.g. "
                             f"sb3_ext.loading.load_actor(run).actor), got "
                             f"{type(actor).__name__}")
        if h_mode not in H_MODES:
            raise ValueError(f"h_mode must be one of {list(H_MODES)}, got {h_mode!r}")
        if h_mode != "real" and actor.map_to_h is None:
            raise ValueError(f"h_mode={h_mode!r} ablates the world model's h and needs a "
                             f"'wm-mappo' or 'wm-local' actor; this one is {actor.algo!r} "
                             "(use 'real')")
        self.actor = actor
        self.name = checked_name(name)
        self.h_mode = h_mode
        self.run_config = run_config
        self.resumed_steps = tuple(int(steps) for steps in resumed_steps)
        self.float64 = float64
        if torch_threads is not None and (not isinstance(torch_threads, int)
                                          or isinstance(torch_threads, bool)
                                          or torch_threads < 1):
            raise ValueError(f"torch_threads must be None or an int >= 1, got "
                             f"{torch_threads!r}")
        self.torch_threads = torch_threads
        self.needs_maps = actor.map_to_h is not None and h_mode != "zeros"
        self._n_scenes = 0

    @property
    def algo(self) -> str:
        """The actor's algo: one of `sb3_ext.algos.ALGOS`."""
        return self.actor.algo

    def check_env(self, env: NavigationEnv) -> None:
        """ValueError if `env`'s observation size or map size differs from the actor's."""
        size = int(env.observation_space(env.possible_agents[0]).shape[0])
        if size != self.actor.obs_dim:
            raise ValueError(f"controller {self.name!r} was trained on local observations of "
                             f"size obs_dim={self.actor.obs_dim}, the env's have size {size}: "
                             "use the env options it was trained with (n_lidar_rays, "
                             "observe_velocity, observe_position)")
        map_to_h = self.actor.map_to_h
        if map_to_h is not None and map_to_h.map_size != env.state_space.shape[0]:
            raise ValueError(f"controller {self.name!r}: encoder map_size={map_to_h.map_size}"
                             f" does not match the env's map size {env.state_space.shape[0]} "
                             "(env option map_resolution)")

    def start(self, episode_seeds: Sequence[int]) -> None:
        """A new batch; "shuffled" needs at least two scenes to take h from another one."""
        if self.h_mode == "shuffled" and len(episode_seeds) < 2:
            raise ValueError(f"h_mode='shuffled' needs batches of >= 2 scenes (scene k takes "
                             f"the h of scene k + 1), got {len(episode_seeds)}")
        self._n_scenes = len(episode_seeds)

    def act(self, observations: Sequence[np.ndarray | None], maps: np.ndarray | None = None
            ) -> Actions:
        """(N, 2) float32 ``tanh(mean)`` for every playing scene.

        One encoder call (when h is needed), one actor forward for all of them.
        """
        check_batch(self.name, observations, self._n_scenes)
        active = _active(observations)
        if not active:
            return [None] * len(observations)
        local = [self._local(observations[k]) for k in active]
        counts = [len(block) for block in local]
        inputs = np.concatenate(local)
        with torch_threads(self.torch_threads):
            if self.actor.map_to_h is not None:
                inputs = np.concatenate([inputs, self._context(active, maps, inputs, counts)],
                                        axis=1)
            actions = self.actor.act_inputs(inputs, float64=self.float64)
        return _scatter(len(observations), active, _split_rows(actions, counts))

    def _local(self, observations: np.ndarray) -> np.ndarray:
        observations = np.asarray(observations, dtype=np.float32)
        if observations.ndim != 2 or observations.shape[1] != self.actor.obs_dim:
            raise ValueError(f"controller {self.name!r}: each scene's observations must be "
                             f"(N, {self.actor.obs_dim}), got {observations.shape}")
        return observations

    def _context(self, active: list[int], maps: np.ndarray | None, local: np.ndarray,
                 counts: list[int]) -> np.ndarray:
        """What follows each playing robot's local observation (h, or f and h), by `h_mode`."""
        width = self.actor.input_dim - self.actor.obs_dim
        if self.h_mode == "zeros":
            return np.zeros((len(local), width), np.float32)
        if maps is None or len(maps) != self._n_scenes:
            raise ValueError(f"controller {self.name!r} needs the (B={self._n_scenes}, S, S, 3)"
                             " maps of all scenes of the batch")
        sources = np.asarray(active)
        if self.h_mode == "shuffled":
            sources = (sources + 1) % self._n_scenes
        scene = np.repeat(np.arange(len(active)), counts)
        return self.actor.context_rows(np.asarray(maps)[sources], local, scene)


@contextlib.contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Run the block on `threads` torch intra-op threads (None: as set), then restore them.

    Used by trained actors and by `mapf_experiment.executors` for each task.
    """
    import torch  # only trained actors and threaded tasks get here

    before = torch.get_num_threads()
    if threads is None or threads == before:
        yield
        return
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


OBSERVATION_OPTIONS = ("n_lidar_rays", "lidar_history", "observe_velocity", "observe_position",
                       "observation_units")
"""The env options that shape a robot's local observation (`NavigationConfig.obs_dim`, units)."""


def observation_options(controller: Controller) -> dict[str, Any]:
    """The `OBSERVATION_OPTIONS` a trained controller's run set (others: none).

    An evaluation merges them over its own env options, so that e.g. a ``wm-local`` policy
    (trained with ``observe_position=True``, `sb3_ext.config.PPOConfig`) sees the observations
    it was trained on while the budget's env options stay the same for every controller.
    """
    run_config = getattr(controller, "run_config", None)
    if run_config is None:
        return {}
    return {key: value for key, value in run_config.env_options.items()
            if key in OBSERVATION_OPTIONS}


REFERENCE_SPECS = ("random", "heuristic", "orca", "orca-sensor")
"""The controllers `controller_from_spec` knows by name (the rest are run folders)."""


def controller_from_spec(spec: str | os.PathLike, *, h_mode: str = "real",
                         name: str | None = None,
                         env_options: dict[str, Any] | None = None,
                         encoder_path: str | os.PathLike | None = None,
                         device: str = "cpu", filtered: bool = False) -> Controller:
    """The controller that `spec` names, optionally behind the safety filter.

    Args:
        spec: "random", "heuristic", "orca" (privileged ORCA), "orca-sensor" (sensor-only
            ORCA), or the path of a run folder / model zip of `sb3_ext.training` (loaded
            without unpickling by `sb3_ext.loading.load_actor`).
        filtered: wrap the controller in the safety filter
            (`mapf_experiment.reference_controllers.FilteredBatchController`); `name` then
            names the filtered controller (default "<name> + filter").
        h_mode: "real", "zeros" or "shuffled" ("wm-mappo" and "wm-local" runs only; see
            `TrainedBatchController`).
        name: the name in the results; default "random", "heuristic", or the run's algo
            (with "-<h_mode>" for an ablation, e.g. "wm-mappo-zeros").
        env_options: the evaluation's env options, which the heuristic reads its LIDAR from.
        encoder_path: passed to `load_actor`.
        device: passed to `load_actor`.
    """
    if filtered:
        inner = controller_from_spec(spec, h_mode=h_mode, env_options=env_options,
                                     encoder_path=encoder_path, device=device)
        return references.FilteredBatchController(inner, name)
    if h_mode not in H_MODES:
        raise ValueError(f"h_mode must be one of {list(H_MODES)}, got {h_mode!r}")
    if spec in ("orca", "orca-sensor"):
        if h_mode != "real":
            raise ValueError(f"h_mode={h_mode!r} applies to 'wm-mappo' and 'wm-local' runs "
                             f"only, not to {spec!r}")
        if spec == "orca":
            return references.OrcaBatchController(name or references.PRIVILEGED_NAME)
        return references.SensorOrcaBatchController(name or references.SENSOR_NAME)
    if spec in ("random", "heuristic"):
        if h_mode != "real":
            raise ValueError(f"h_mode={h_mode!r} applies to 'wm-mappo' and 'wm-local' runs "
                             f"only, not to {spec!r}")
        if spec == "random":
            return RandomBatchController(name or "random")
        return HeuristicBatchController(env_options or {}, name or "heuristic")
    from sb3_ext.loading import load_actor  # needs the rl extra (torch, SB3)

    path = Path(spec)
    if not path.exists():
        raise ValueError(f"controller spec {str(spec)!r} is neither one of "
                         f"{list(REFERENCE_SPECS)} nor an existing run folder or model zip")
    loaded = load_actor(path, encoder_path=encoder_path, device=device)
    resumed = [int(resume["num_timesteps"]) for resume in loaded.run.get("resumes", [])]
    return TrainedBatchController(loaded.actor, name or default_trained_name(loaded.algo, h_mode),
                             h_mode, run_config=loaded.config, resumed_steps=resumed)
