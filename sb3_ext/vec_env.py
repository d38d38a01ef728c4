"""The SB3 VecEnv of the navigation task: SuperSuit's recipe with its seeding fixed.

`make_vec_env` builds::

    mapf_env.parallel_env(n_agents, **env_options)      # one scene of N robots
      → LayoutWrapper(algo, encoder)                     # each agent's flat observation
      → ss.pettingzoo_env_to_vec_env_v1                  # one sub-env per agent (N)
      → ss.concat_vec_envs_v1(n_envs, num_cpus, base_class="stable_baselines3")
      → MapfVecEnv                                       # the fixes below

so ``num_envs = n_envs · n_agents`` and sub-env ``k · n_agents + i`` is agent i of scene k.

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
  fixing there; the last step's infos also keep ``"metrics"`` and ``"agent_metrics"``.

**WM-MAPPO encodes all scenes at once.** In-process (``num_cpus`` 0 or 1, ``batch_maps``),
every scene's `LayoutWrapper` defers h (``defer_h``) and `MapfVecEnv` encodes the queued maps
of all scenes in ONE ``MapToLatent.encode_maps`` call per ``step``/``reset`` (batch n_envs,
plus one terminal map per scene whose episode ended in that step, since its
``terminal_observation`` carries the terminal scene's h), then writes h into the returned
observation rows and, in place, into the ``terminal_observation`` arrays. It uses scene 0's
copy of the encoder. With worker processes each scene keeps encoding its own map (batch 1).

Reset options (e.g. a scripted layout, ``set_options``) reach only the next explicit
``reset``: SuperSuit's auto-reset at an episode's end passes none.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import supersuit as ss
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)
from supersuit.vector import ConcatVecEnv, ProcConcatVec

import mapf_env
from sb3_ext.algos import check_algo
from sb3_ext.map_to_latent import MapEncoderLike
from sb3_ext.observations import LayoutWrapper


class MapfVecEnv(VecEnvWrapper):
    """SuperSuit's SB3 VecEnv of `n_scenes` scenes of `n_agents` agents, seeding fixed.

    ``seed(s)`` follows SB3: it takes effect at the next ``reset()``, which resets scene k with
    seed ``s + k``; ``seed(s)[i]`` is the seed of the scene of sub-env i. ``set_options`` takes
    one dict for every scene (the options of ``mapf_env.NavigationEnv.reset``), also used at
    the next ``reset()`` only.

    Attributes: ``algo``, ``n_agents``, ``n_scenes``, ``obs_dim`` (the env's local
    observation), ``context_dim`` (latent_dim for "wm-mappo", else 0), ``slices``
    (`sb3_ext.observations.layout_slices`).
    """

    def __init__(self, venv: VecEnv, layout_env: LayoutWrapper, batch_maps: bool = True
                 ) -> None:
        super().__init__(venv)
        self.algo = layout_env.algo
        self.n_agents = layout_env.n_agents
        self.n_scenes = venv.num_envs // self.n_agents
        self.obs_dim = layout_env.obs_dim
        self.context_dim = layout_env.context_dim
        self.slices = dict(layout_env.slices)
        self._next_seed: int | None = None
        self._next_options: dict[str, Any] | None = None
        # in-process "wm-mappo": the scenes' LayoutWrappers, whose maps are encoded together
        self._scenes: list[LayoutWrapper] = []
        if self.algo == "wm-mappo" and batch_maps and isinstance(venv.venv, ConcatVecEnv):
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
        return [self._next_seed + i // self.n_agents for i in range(self.num_envs)]

    def set_options(self, options: list[dict] | dict | None = None) -> None:
        """Reset options for every scene at the next reset (one dict; a list must repeat it)."""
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
        observations, infos = _reset_scenes(self.venv.venv, self.n_agents, seed, options)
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
        h = self._scenes[0].map_to_h.encode_maps(
            np.stack([map_ for queued in pending for map_, _ in queued]))
        first, n = 0, self.n_agents
        for k, queued in enumerate(pending):
            for j, (_, rows) in enumerate(queued):  # oldest first: terminal, then current
                rows[:, self.obs_dim:] = h[first + j]
            first += len(queued)
            observations[k * n:(k + 1) * n, self.obs_dim:] = h[first - 1]
        return observations


def _reset_scenes(venv: Any, n_agents: int, seed: int | None, options: dict | None
                  ) -> tuple[np.ndarray, list[dict]]:
    """Reset SuperSuit's gymnasium-level vec env with seed ``seed + k`` for scene k."""
    if isinstance(venv, ConcatVecEnv):  # in-process: already gives vec_envs[k] seed + k
        observations, infos = venv.reset(seed=seed, options=options)
        return observations, [dict(info) for info in infos]
    if isinstance(venv, ProcConcatVec):
        # Its reset would give process p seed + p; send each process the seed of its first
        # scene instead, so that its ConcatVecEnv hands out seed + k to scene k.
        for pipe, start in zip(venv.pipes, venv.idx_starts, strict=False):
            first_scene_seed = None if seed is None else seed + start // n_agents
            pipe.send(("reset", (first_scene_seed, options)))
        per_process = venv._receive_info()  # [(index within process, info)] per process
        infos: list[dict] = [{} for _ in range(venv.num_envs)]
        for start, pairs in zip(venv.idx_starts, per_process, strict=False):
            for index, info in pairs:
                infos[start + index] = dict(info)
        return venv.observations_buffers.copy(), infos
    raise TypeError(f"unexpected SuperSuit vector env {type(venv).__name__}; expected "
                    "ConcatVecEnv or ProcConcatVec (supersuit 3.11)")


def make_vec_env(algo: str, n_agents: int, n_envs: int = 1, *,
                 env_options: dict | None = None, encoder: MapEncoderLike | None = None,
                 seed: int | None = 0, num_cpus: int = 0, batch_maps: bool = True
                 ) -> MapfVecEnv:
    """The SB3 VecEnv of `n_envs` navigation scenes of `n_agents` agents in one layout.

    Args:
        algo: "ippo", "mappo" or "wm-mappo" (`sb3_ext.algos`; the layouts of
            `sb3_ext.observations`).
        n_agents: robots per scene; ``num_envs = n_envs * n_agents``.
        n_envs: independent scenes.
        env_options: other options of ``mapf_env.parallel_env`` (`NavigationConfig` fields,
            ``render_mode``); not ``n_agents``.
        encoder: the `MapEncoderLike` for "wm-mappo" (copied into every scene).
        seed: seed of the first ``reset()``: scene k gets ``seed + k``; None for a random one.
        num_cpus: 0 or 1 steps every scene in this process; more spreads the scenes over
            ``min(num_cpus, n_envs)`` worker processes (SuperSuit's ``ProcConcatVec``).
        batch_maps: "wm-mappo" in-process: encode the maps of all scenes in one call per
            step (the default); False lets each scene encode its own map (batch 1).
    """
    check_algo(algo)
    if n_agents < 1 or n_envs < 1 or num_cpus < 0:
        raise ValueError(f"n_agents and n_envs must be >= 1 and num_cpus >= 0, got "
                         f"{n_agents}, {n_envs}, {num_cpus}")
    options = dict(env_options or {})
    if "n_agents" in options:
        raise ValueError("give n_agents as make_vec_env's argument, not in env_options")
    layout_env = LayoutWrapper(mapf_env.parallel_env(n_agents=n_agents, **options), algo,
                               encoder)
    per_agent = ss.pettingzoo_env_to_vec_env_v1(layout_env)
    scenes = ss.concat_vec_envs_v1(per_agent, n_envs, num_cpus=num_cpus,
                                   base_class="stable_baselines3")
    venv = MapfVecEnv(scenes, layout_env, batch_maps)
    venv.seed(seed)
    return venv
