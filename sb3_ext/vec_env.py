"""The SB3 VecEnv of the navigation task: SuperSuit's recipe with its seeding fixed.

`make_mapf_vec_env` (formerly ``make_vec_env``, a name that shadowed SB3's own
``make_vec_env``; the old name still works, with a DeprecationWarning, for one more release)
builds, for every scene k of N_k robots::

    mapf_env.parallel_env(N_k, **env_options)           # one scene of N_k robots
      → LayoutWrapper(algo, encoder, critic_agents)      # each agent's flat observation
      → ss.pettingzoo_env_to_vec_env_v1                  # one sub-env per agent (N_k)

and concatenates the scenes with SuperSuit's ``ConcatVecEnv`` (in-process) or
``ProcConcatVec`` (``num_cpus > 1``; each process a ``ConcatVecEnv`` of consecutive scenes)
→ ``SB3VecEnvWrapper`` → `MapfVecEnv` (the fixes below). That is ``ss.concat_vec_envs_v1`` built
from one constructor per scene instead of ``n_envs`` clones of one env, so that scenes may
differ in N: **a mixed crowd**. ``n_agents`` is one count or a list of counts, scene k getting
``counts[k % len(counts)]`` robots; each scene is a copy of a prototype of its count (env,
layout and encoder, as ``concat_vec_envs_v1`` copies its env). Sub-envs are numbered scene by
scene: ``num_envs = sum(N_k)``, scene k's agents are sub-envs ``scene_starts[k] + i`` and
``scene_of_env`` maps each sub-env to its scene; with one count, sub-env ``k · N + i`` is
agent i of scene k. In a MAPPO mix every scene pads its critic block to the largest count
(``critic_agents``, `sb3_ext.observations`), so all sub-envs share one observation space.
(SuperSuit's ``MakeCPUAsyncConstructor`` cannot be used for a mix: it sizes its buffers as
``scenes · first scene's N``.)

What SuperSuit 3.11 does, read from its source and checked by ``tests/sb3_ext``:

- **Seeding is broken.** ``SB3VecEnvWrapper.seed`` (and so ``reset(seed)`` and
  ``PPO(..., seed=s)``, which calls ``env.seed``) raise AttributeError: the gymnasium vector env
  below it has no ``seed``. Its ``reset`` never passes a seed down. Seeding the ParallelEnv
  before wrapping, as the tutorials do, makes all ``n_envs`` scenes identical, because
  ``concat_vec_envs_v1`` cloudpickles that one env ``n_envs`` times, RNG state included.
  With ``num_cpus > 1`` its reset gives process p seed ``s + p`` and scene j inside it
  ``s + p + j``, so two scenes share a seed whenever a process holds more than one scene.
  `MapfVecEnv` implements SB3's ``seed`` contract (stored, applied at the next ``reset``) and
  resets scene k with seed ``seed + k`` in-process and multi-process alike; later resets
  (SuperSuit's auto-reset at episode end) continue each scene's own ``np_random`` stream, so
  two builds with the same seed give identical trajectories, with or without processes.
- **Multi-process reset infos** come back as one compressed list per process; they are
  restored to one dict per sub-env. Its step infos share one ``{}`` object among all
  sub-envs with empty infos; each gets its own dict.
- **get_attr is missing** below ``SB3VecEnvWrapper``, so SB3 warned "render_mode is not
  defined" and set it to None; `MapfVecEnv` answers ``get_attr("render_mode")`` itself.
- **Truncation reaches SB3 intact.** ``SB3VecEnvWrapper`` folds truncation into ``done`` and
  drops the truncation flags, so SB3 bootstraps only through ``info["TimeLimit.truncated"]``
  plus ``info["terminal_observation"]``. ``mapf_env`` puts the first in every agent's info at
  the step limit (never at termination) and ``MarkovVectorEnv`` adds the second (this
  layout's observation) to every agent's info at the end of the episode, so nothing needs
  fixing there; the last step's infos also keep the episode metrics (``metric_<name>``,
  ``agent_<name>``). That needs empty reset infos (env option ``reset_infos=False``, which
  `make_mapf_vec_env` sets): ``MarkovVectorEnv`` merges the auto-reset's infos over the last
  step's, and mapf_env's full reset infos (the same keys, neutral values) would overwrite
  ``TimeLimit.truncated`` and the metrics.

**WM-MAPPO encodes all scenes at once.** In-process (``num_cpus`` 0 or 1, ``batch_maps``),
every scene's `LayoutWrapper` defers h (``defer_h``) and `MapfVecEnv` encodes the queued maps
of all scenes in ONE ``MapToLatent.encode_maps`` call per ``step``/``reset`` (batch n_envs,
plus one terminal map per scene whose episode ended in that step, since its
``terminal_observation`` carries the terminal scene's h), then writes h into the returned
observation rows (each scene's h into its own rows, by ``scene_of_env``, a mix included) and,
in place, into the ``terminal_observation`` arrays. It uses scene 0's copy of the encoder. With
worker processes each scene keeps encoding its own map (batch 1). "wm-local" is batched the
same way: the same one call (`sb3_ext.map_to_latent.MapToLatent.encode_local`) also gives f
for every robot of every queued map, sampled in one vectorized gather at the positions its
rows carry, written before h (``[local | f | h]``).

**Per-robot respawn** (env option ``contact_response="respawn"``): a robot whose attempt a
contact ends keeps its place in ``agents`` with ``terminations`` True and its fresh first
observation, so ``MarkovVectorEnv`` (which ends a scene only when every agent is done) passes
that one sub-env ``done`` with the new attempt's observation and leaves the scene running. SB3
then treats it as a terminal step: no ``terminal_observation`` is added (there is none to
bootstrap from, and the env sets ``TimeLimit.truncated`` False for it even at the step limit),
so its value target stops there. SB3's ``VecMonitor`` therefore counts each *attempt* as an
episode (``rollout/ep_rew_mean`` / ``ep_len_mean`` are per attempt), while the team metrics of
`sb3_ext.callbacks.MapfMetricsCallback` still come once per scene episode (only its last step
carries them), ``mapf/respawns_per_agent`` among them.

Reset options (e.g. a scripted layout, ``set_options``) reach only the next explicit
``reset``: SuperSuit's auto-reset at an episode's end passes none.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import cloudpickle
import numpy as np
import supersuit as ss
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)
from supersuit.vector import ConcatVecEnv, ProcConcatVec
from supersuit.vector.constructors import call_wrap
from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

import mapf_env
from sb3_ext.config import check_agent_mix, scene_sizes
from sb3_ext.map_to_latent import MapEncoderLike
from sb3_ext.observations import LayoutWrapper


class MapfVecEnv(VecEnvWrapper):
    """SuperSuit's SB3 VecEnv of `n_scenes` scenes (of `scene_sizes` agents), seeding fixed.

    ``seed(s)`` follows SB3: it takes effect at the next ``reset()``, which resets scene k with
    seed ``s + k``; ``seed(s)[i]`` is the seed of the scene of sub-env i. ``set_options`` takes
    one dict for every scene (the options of ``mapf_env.NavigationEnv.reset``), also used at
    the next ``reset()`` only.

    Args:
        venv: SuperSuit's ``SB3VecEnvWrapper`` of the scenes' ``ConcatVecEnv`` or
            ``ProcConcatVec``.
        layout_env: a `LayoutWrapper` of the scenes' layout (any scene's: algo, obs_dim,
            context_dim and slices are the same in all).
        batch_maps: see `make_mapf_vec_env`.
        scene_sizes: agents of each scene, in sub-env order; None: ``num_envs //
            layout_env.n_agents`` scenes of ``layout_env.n_agents``.

    Attributes: ``algo``; ``scene_sizes`` (tuple, agents per scene), ``scene_starts`` (tuple,
    each scene's first sub-env), ``scene_of_env`` (int array (num_envs,), sub-env → scene),
    ``agent_counts`` (the distinct scene sizes, in order of first appearance), ``n_agents``
    (the int N when all scenes have N agents; for a mixed crowd the tuple ``agent_counts``),
    ``n_scenes``, ``obs_dim`` (the env's local observation), ``context_dim`` (latent_dim for
    "wm-mappo" and "wm-local", else 0), ``spatial_dim`` (F of "wm-local", else 0), ``slices``
    (`sb3_ext.observations.layout_slices`), ``layout`` (the scenes'
    `sb3_ext.observations.ObservationLayout`, of which the last four are copies).
    """

    def __init__(self, venv: VecEnv, layout_env: LayoutWrapper, batch_maps: bool = True,
                 scene_sizes: Sequence[int] | None = None) -> None:
        super().__init__(venv)
        self.algo = layout_env.algo
        if scene_sizes is None:
            scene_sizes = [layout_env.n_agents] * (venv.num_envs // layout_env.n_agents)
        self.scene_sizes = tuple(int(size) for size in scene_sizes)
        if sum(self.scene_sizes) != venv.num_envs or min(self.scene_sizes, default=0) < 1:
            raise ValueError(f"scene_sizes {self.scene_sizes} must be >= 1 each and sum to the "
                             f"{venv.num_envs} sub-envs")
        self.n_scenes = len(self.scene_sizes)
        self.scene_starts = tuple(int(i) for i in np.cumsum((0, *self.scene_sizes[:-1])))
        self.scene_of_env = np.repeat(np.arange(self.n_scenes), self.scene_sizes)
        self.scene_of_env.flags.writeable = False
        self.agent_counts = tuple(dict.fromkeys(self.scene_sizes))
        self.n_agents: int | tuple[int, ...] = (
            self.agent_counts[0] if len(self.agent_counts) == 1 else self.agent_counts)
        self.layout = layout_env.layout  # the scenes' layout, resolved when they were built
        self.obs_dim = self.layout.obs_dim
        self.context_dim = self.layout.context_dim
        self.spatial_dim = self.layout.spatial_dim
        self.slices = dict(self.layout.slices)
        self._next_seed: int | None = None
        self._next_options: dict[str, Any] | None = None
        # in-process world model: the scenes' LayoutWrappers, whose maps are encoded together
        self._scenes: list[LayoutWrapper] = []
        if self.layout.world_model and batch_maps and isinstance(venv.venv, ConcatVecEnv):
            self._scenes = [markov.par_env for markov in venv.venv.vec_envs]
            for scene in self._scenes:
                scene.defer_h = True

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """SB3's get_attr; "render_mode" answered here (SuperSuit's vec envs lack get_attr)."""
        if attr_name == "render_mode":
            count = len(self._get_indices(indices))
            return [self.venv.render_mode] * count
        return self.venv.get_attr(attr_name, indices)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the next reset: scene k gets ``seed + k`` (a random seed when None)."""
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._next_seed = int(seed)
        return [self._next_seed + int(scene) for scene in self.scene_of_env]

    def set_options(self, options: list[dict] | dict | None = None) -> None:
        """Reset options for every scene at the next reset (one dict; a list must repeat it).

        A scripted layout (``agent_positions``, ``goal_positions``) has one N, so in a mixed
        crowd the reset of the scenes of another N refuses it (mapf_env's ValueError).
        """
        if isinstance(options, list):
            if any(item != options[0] for item in options):
                raise ValueError("MapfVecEnv takes one options dict for all scenes (its agents "
                                 "share a scene); got differing per-sub-env options")
            options = options[0] if options else None
        self._next_options = dict(options) if options else None

    def reset(self) -> VecEnvObs:
        """Reset every scene (seeded/with options if `seed`/`set_options` was called)."""
        seed, options = self._next_seed, self._next_options
        self._next_seed = self._next_options = None
        observations, infos = _reset_scenes(self.venv.venv, self.scene_of_env, seed, options)
        self.venv.reset_infos = self.reset_infos = infos
        return self._fill_h(observations)

    def step_wait(self) -> VecEnvStepReturn:
        """SuperSuit's step, every sub-env with its own info dict."""
        observations, rewards, dones, infos = self.venv.step_wait()
        return (self._fill_h(observations), rewards, dones,
                [info if info else {} for info in infos])

    def _fill_h(self, observations: np.ndarray) -> np.ndarray:
        """Write h into `observations` (and queued terminal observations).

        One encoder call for the maps of all scenes (see the module docstring); a no-op unless
        deferred.
        """
        if not self._scenes:
            return observations
        pending = [scene.take_pending() for scene in self._scenes]
        if any(len(queued) not in (1, 2) for queued in pending):
            raise RuntimeError(f"expected 1 or 2 queued maps per scene, got "
                               f"{[len(queued) for queued in pending]}")
        maps = np.stack([map_ for queued in pending for map_, _ in queued])
        if self.algo == "wm-local":
            return self._fill_local(observations, pending, maps)
        h = self._scenes[0].map_to_h.encode_maps(maps)
        current = np.cumsum([len(queued) for queued in pending]) - 1  # each scene's last map
        for k, queued in enumerate(pending):
            if len(queued) == 2:  # oldest first: the terminal rows, then the current ones
                queued[0][1][:, self.obs_dim:] = h[current[k] - 1]
        observations[:, self.obs_dim:] = h[current][self.scene_of_env]
        return observations

    def _fill_local(self, observations: np.ndarray,
                    pending: list[list[tuple[np.ndarray, np.ndarray]]], maps: np.ndarray
                    ) -> np.ndarray:
        """"wm-local": ``[f | h]`` into every queued row block and `observations`, one call."""
        blocks = [rows for queued in pending for _, rows in queued]
        rows = np.concatenate(blocks)
        scene = np.repeat(np.arange(len(blocks)), [len(block) for block in blocks])
        start = self.obs_dim
        h, f = self._scenes[0].map_to_h.encode_local(maps, rows[:, start - 2:start], scene)
        rows[:, start:start + self.spatial_dim] = f
        rows[:, start + self.spatial_dim:] = h[scene]
        # back into the queued arrays (terminal observations are referenced from infos)
        for block, filled in zip(blocks, np.split(rows, np.cumsum([len(b) for b in blocks])[:-1]),
                                 strict=True):
            block[:, start:] = filled[:, start:]
        # each scene's last block is its current observation; scenes are in sub-env order
        observations[:, start:] = np.concatenate([queued[-1][1][:, start:] for queued in pending])
        return observations


def _reset_scenes(venv: Any, scene_of_env: np.ndarray, seed: int | None, options: dict | None
                  ) -> tuple[np.ndarray, list[dict]]:
    """Reset SuperSuit's gymnasium-level vec env with seed ``seed + k`` for scene k."""
    if isinstance(venv, ConcatVecEnv):  # in-process: already gives vec_envs[k] seed + k
        observations, infos = venv.reset(seed=seed, options=options)
        return observations, [dict(info) for info in infos]
    if isinstance(venv, ProcConcatVec):
        # Its reset would give process p seed + p; send each process the seed of its first
        # scene instead, so that its ConcatVecEnv hands out seed + k to scene k.
        for pipe, start in zip(venv.pipes, venv.idx_starts, strict=False):
            first_scene_seed = None if seed is None else seed + int(scene_of_env[start])
            pipe.send(("reset", (first_scene_seed, options)))
        per_process = venv._receive_info()  # [(index within process, info)] per process
        infos: list[dict] = [{} for _ in range(venv.num_envs)]
        for start, pairs in zip(venv.idx_starts, per_process, strict=False):
            for index, info in pairs:
                infos[start + index] = dict(info)
        return venv.observations_buffers.copy(), infos
    raise TypeError(f"unexpected SuperSuit vector env {type(venv).__name__}; expected "
                    "ConcatVecEnv or ProcConcatVec (supersuit 3.11)")


def make_mapf_vec_env(algo: str, n_agents: int | Sequence[int], n_envs: int = 1, *,
                      env_options: dict | None = None, encoder: MapEncoderLike | None = None,
                      seed: int | None = 0, num_cpus: int = 0, batch_maps: bool = True
                      ) -> MapfVecEnv:
    """The SB3 VecEnv of `n_envs` navigation scenes in one layout (module docstring).

    Args:
        algo: "ippo", "mappo" or "wm-mappo" (`sb3_ext.algos`; the layouts of
            `sb3_ext.observations`).
        n_agents: robots per scene, an int; or the distinct counts of a mixed crowd, scene k
            getting ``n_agents[k % len(n_agents)]``. ``num_envs`` is the sum over the scenes.
        n_envs: independent scenes; at least ``len(n_agents)``.
        env_options: other options of ``mapf_env.parallel_env`` (`NavigationConfig` fields,
            ``render_mode``); not ``n_agents``.
        encoder: the `MapEncoderLike` for "wm-mappo" (copied into every scene).
        seed: seed of the first ``reset()``: scene k gets ``seed + k``; None for a random one.
        num_cpus: 0 or 1 steps every scene in this process; more spreads the scenes over
            ``min(num_cpus, n_envs)`` worker processes (SuperSuit's ``ProcConcatVec``).
        batch_maps: "wm-mappo" in-process: encode the maps of all scenes in one call per
            step (the default); False lets each scene encode its own map (batch 1).
    """
    counts = check_agent_mix(n_agents)  # algo: checked by the scenes' ObservationLayout
    counts = (counts,) if isinstance(counts, int) else counts
    if n_envs < len(counts) or num_cpus < 0:
        raise ValueError(f"n_envs must be at least the number of agent counts ({len(counts)}) "
                         f"and num_cpus >= 0, got n_envs={n_envs}, num_cpus={num_cpus}")
    options = dict(env_options or {})
    if "n_agents" in options:
        raise ValueError("give n_agents as make_mapf_vec_env's argument, not in env_options")
    if options.get("reset_infos", False):
        raise ValueError("env option reset_infos must be False in a SuperSuit vec env (its "
                         "auto-reset merges reset infos over the last step's); leave it out")
    options["reset_infos"] = False
    critic_agents = max(counts) if algo == "mappo" else None
    layouts = {count: LayoutWrapper(mapf_env.parallel_env(n_agents=count, **options), algo,
                                    encoder, critic_agents) for count in counts}
    prototypes = {count: ss.pettingzoo_env_to_vec_env_v1(layout)
                  for count, layout in layouts.items()}
    first = prototypes[counts[0]]
    # one pickle per count (env, layout, encoder), one copy of it per scene
    pickles = {count: cloudpickle.dumps(prototype) for count, prototype in prototypes.items()}
    sizes = scene_sizes(counts, n_envs)
    scene_fns = [_Copy(pickles[size]) for size in sizes]
    if min(num_cpus, n_envs) <= 1:
        scenes = ConcatVecEnv(scene_fns, first.observation_space, first.action_space)
    else:
        scenes = _process_scenes(scene_fns, sum(sizes), min(num_cpus, n_envs), first)
    venv = MapfVecEnv(SB3VecEnvWrapper(scenes), layouts[counts[0]], batch_maps, sizes)
    venv.seed(seed)
    return venv


def make_vec_env(*args: Any, **kwargs: Any) -> MapfVecEnv:
    """Deprecated name of `make_mapf_vec_env` (it shadowed SB3's ``make_vec_env``)."""
    warnings.warn("sb3_ext.make_vec_env is renamed make_mapf_vec_env (it shadowed SB3's "
                  "make_vec_env, which has another signature); the old name goes in the next "
                  "release", DeprecationWarning, stacklevel=2)
    return make_mapf_vec_env(*args, **kwargs)


class _Copy:
    """A scene constructor: a fresh copy of a pickled prototype (picklable, for processes)."""

    def __init__(self, pickled: bytes) -> None:
        self.pickled = pickled

    def __call__(self) -> Any:
        return cloudpickle.loads(self.pickled)


def _process_scenes(scene_fns: list[_Copy], num_envs: int, num_processes: int,
                    example: Any) -> ProcConcatVec:
    """``ProcConcatVec`` of consecutive scenes per process, as ``MakeCPUAsyncConstructor``.

    It groups like SuperSuit (``ceil(n_envs / num_processes)`` scenes per process) but is given
    the true total of sub-envs, which SuperSuit computes as ``scenes · first scene's N``.
    """
    per_process = -(-len(scene_fns) // num_processes)
    groups = [scene_fns[i:i + per_process] for i in range(0, len(scene_fns), per_process)]
    return ProcConcatVec([call_wrap(ConcatVecEnv, group) for group in groups],
                         example.observation_space, example.action_space, num_envs,
                         example.metadata)
