"""Per-agent observation layouts of IPPO, MAPPO, WM-MAPPO and WM-local, as a PettingZoo wrapper.

SuperSuit's ``pettingzoo_env_to_vec_env_v1`` turns every agent into one sub-environment of an
SB3 VecEnv, so SB3 only ever sees one agent's flat observation. Whatever the actor or the
critic needs must therefore be packed into that vector *before* SuperSuit, which is what
`LayoutWrapper` does. With D = the env's local observation size (14 by default), N = the
number of agents, C = ``critic_agents`` (N unless given), L = ``encoder.latent_dim`` and
F = ``encoder.spatial_dim``:

| algo       | per-agent observation                                        | size       |
|------------|--------------------------------------------------------------|------------|
| "ippo"     | local                                                        | D          |
| "mappo"    | local, then all agents' local observations, own first, then  | D + C·D    |
|            | zeros for the C - N missing agents                           |            |
| "wm-mappo" | local, then h = encoder(global map), same for everyone       | D + L      |
| "wm-local" | local (its last two values the robot's position), then f =   | D + F + L  |
|            | the encoder's spatial feature map at the robot's position,   |            |
|            | then h                                                       |            |

"wm-local" needs the env option ``observe_position=True`` (the position is the last two values
of the local observation, (x, y) / half_size) and an encoder with a spatial feature map
(`sb3_ext.map_to_latent.SpatialMapEncoderLike`); f comes from the same single encoder call as
h (`sb3_ext.map_to_latent.MapToLatent.encode_local`). f sits right after the local
observation because it is agent-specific: the policy's trunk (`sb3_ext.networks`) embeds
``[local | f]`` with its first layer and concatenates h, the scene-wide context, after it, so
the trunk keeps WM-MAPPO's width 2·L whatever F is.

In "mappo" the critic block of agent i is the rotation ``obs[i], obs[i+1], …, obs[i-1]``
(indices mod N), so the critic always knows whose value it predicts and the other agents keep a
fixed relative order. ``critic_agents = C > N`` pads that block with ``(C - N)·D`` zeros, so
that scenes of different N (a mixed crowd, `sb3_ext.vec_env`) share one observation size and
one critic; the slot of an absent robot holds zeros.

In "wm-mappo" and "wm-local" h (and f) is computed **once per environment step** (and on
reset) from ``env.state()`` for the whole scene and broadcast to all agents: never once per
agent. With ``defer_h = True`` (set by `sb3_ext.vec_env.MapfVecEnv` on its in-process scenes)
the wrapper leaves h (and f) as NaN and queues ``(map, observation rows)`` for `take_pending`,
so that the vec env encodes the maps of all scenes in one batched call and writes them in
afterwards.

`layout_slices` tells a policy which slice of the flat vector its actor and its critic read;
the actor never reads the MAPPO critic block, so a trained actor runs with any N.

The encoder is anything satisfying `sb3_ext.map_to_latent.MapEncoderLike`: the plug-in
interface of WM-MAPPO's communication block (``wm_encoder.export.FrozenEncoder`` is the trained
one; ``sb3_ext.representations.DownsampledMap`` a trivial baseline). `LayoutWrapper` encodes
through `sb3_ext.map_to_latent.MapToLatent`, the one home of "map → h" (wrapping the encoder
unless it is given one). This module needs neither Stable-Baselines3 nor torch.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from sb3_ext.algos import check_algo, uses_world_model
from sb3_ext.map_to_latent import (
    MapEncoderLike,
    MapToLatent,
    check_map_encoder,
    check_spatial_encoder,
)

AgentID = str


@dataclass(frozen=True)
class ObservationLayout:
    """The flat per-agent observation of one variant, resolved (and checked) once.

    Attributes:
        algo: one of `sb3_ext.algos.ALGOS`.
        obs_dim: D, the env's local observation size.
        critic_agents: agents in MAPPO's critic block (``critic_agents`` when padded; N
            otherwise, where it is not used).
        context_dim: ``latent_dim`` for "wm-mappo" and "wm-local" (>= 1); ignored otherwise.
        spatial_dim: the encoder's ``spatial_dim`` for "wm-local" (>= 1); ignored otherwise.

    ValueError on construction for an unknown algo or sizes the algo cannot use; `width` and
    `slices` are then computed once, so an env build checks its layout once.
    """

    algo: str
    obs_dim: int
    critic_agents: int
    context_dim: int = 0
    spatial_dim: int = 0

    def __post_init__(self) -> None:
        # the algo checked once, and what it implies kept (the cached world_model)
        self.__dict__["world_model"] = uses_world_model(check_algo(self.algo))
        if self.obs_dim < 1 or self.critic_agents < 1:
            raise ValueError(f"obs_dim and n_agents must be >= 1, got {self.obs_dim}, "
                             f"{self.critic_agents}")
        if self.world_model and self.context_dim < 1:
            raise ValueError(f"algo {self.algo!r} needs context_dim = latent_dim >= 1, "
                             f"got {self.context_dim}")
        if self.algo == "wm-local" and self.spatial_dim < 1:
            raise ValueError(f"algo 'wm-local' needs spatial_dim >= 1, got {self.spatial_dim}")

    @functools.cached_property
    def world_model(self) -> bool:
        """Whether the layout carries the frozen encoder's output (h, and f for "wm-local")."""
        return uses_world_model(self.algo)

    @functools.cached_property
    def width(self) -> int:
        """Length of the flat per-agent observation."""
        if self.algo == "mappo":
            return self.obs_dim + self.obs_dim * self.critic_agents
        if self.algo == "wm-mappo":
            return self.obs_dim + self.context_dim
        if self.algo == "wm-local":
            return self.obs_dim + self.spatial_dim + self.context_dim
        return self.obs_dim

    @functools.cached_property
    def slices(self) -> dict[str, slice]:
        """Which features of the flat observation each part of a policy reads (`layout_slices`)."""
        end = self.width
        local = slice(0, self.obs_dim)
        context = slice(self.obs_dim, end)
        if self.algo == "mappo":
            return {"actor": local, "critic": context, "local": local, "context": context}
        everything = slice(0, end)
        slices = {"actor": everything, "critic": everything, "local": local, "context": context}
        if self.algo == "wm-local":
            slices["spatial"] = slice(self.obs_dim, self.obs_dim + self.spatial_dim)
            slices["h"] = slice(self.obs_dim + self.spatial_dim, end)
        return slices


def layout_dim(algo: str, obs_dim: int, n_agents: int, context_dim: int = 0,
               spatial_dim: int = 0) -> int:
    """Length of the flat per-agent observation of `algo` (`ObservationLayout.width`).

    `n_agents` is the number of agents in MAPPO's critic block (``critic_agents`` when padded).
    """
    return ObservationLayout(algo, obs_dim, n_agents, context_dim, spatial_dim).width


def layout_slices(algo: str, obs_dim: int, n_agents: int, context_dim: int = 0,
                  spatial_dim: int = 0) -> dict[str, slice]:
    """Which features of the flat observation each part of a policy reads.

    Returns ``{"actor": slice, "critic": slice, "local": slice, "context": slice}``:

    - "ippo": actor and critic read the local observation ``[0, obs_dim)``.
    - "mappo": the actor reads the local observation; the critic reads the block of all
      agents' observations, own first, ``[obs_dim, obs_dim + n_agents·obs_dim)``, where
      `n_agents` counts the block's agents (``critic_agents`` when it is padded).
    - "wm-mappo": actor and critic read local + h, ``[0, obs_dim + context_dim)``.
    - "wm-local": actor and critic read local + f + h, ``[0, obs_dim + spatial_dim +
      context_dim)``; it has two more keys, "spatial" (f) and "h".

    "local" is always ``[0, obs_dim)``; "context" is what follows it (the MAPPO critic block,
    h, or f and h; empty for IPPO), so a network can split local and h inside the actor's
    slice. `context_dim` is ``latent_dim`` for "wm-mappo" and "wm-local" (must be ≥ 1),
    `spatial_dim` the encoder's ``spatial_dim`` for "wm-local" (≥ 1); both are ignored
    otherwise.
    """
    return dict(ObservationLayout(algo, obs_dim, n_agents, context_dim, spatial_dim).slices)


def rotation_indices(n_agents: int) -> np.ndarray:
    """(N, N) int array whose row i is ``i, i+1, …, i-1`` (mod N): own index first."""
    steps = np.arange(n_agents)
    return (steps[:, None] + steps[None, :]) % n_agents


class LayoutWrapper(BaseParallelWrapper):
    """Rewrites every agent's observation into the flat vector of one variant's layout.

    Args:
        par_env: a PettingZoo ParallelEnv whose agents share one 1-D Box observation space,
            and that returns an observation for every possible agent at every step (as
            ``mapf_env.NavigationEnv`` does: agents stay until the episode ends). For
            "wm-mappo" and "wm-local" it must have ``state()`` and a ``state_space`` of shape
            (S, S, 3); for "wm-local" also ``observe_position=True`` in its ``config``.
        algo: one of `sb3_ext.algos.ALGOS` (see the module docstring).
        encoder: a `MapEncoderLike`, required for "wm-mappo" and "wm-local" (there with a
            spatial feature map, `SpatialMapEncoderLike`) and ignored otherwise.
        critic_agents: "mappo": agents in the critic block, >= the env's N (default N); the
            block holds the N agents' observations, then zeros up to ``critic_agents·D``.
            Ignored otherwise.

    Rewards, terminations, truncations and infos are passed through untouched (the same
    dict objects). Observation spaces are one cached float32 Box; h is unbounded (±inf).
    Raises ValueError for an unknown algo, a missing encoder, an encoder whose ``map_size``
    differs from the env's map size, ``critic_agents`` below N, and for "wm-local" an encoder
    without a spatial feature map or an env without ``observe_position``.
    """

    def __init__(self, par_env: ParallelEnv, algo: str, encoder: MapEncoderLike | None = None,
                 critic_agents: int | None = None) -> None:
        super().__init__(par_env)
        self.algo = algo  # checked once, by the ObservationLayout below
        agents = list(par_env.possible_agents)
        base = par_env.observation_space(agents[0])
        if not isinstance(base, gymnasium.spaces.Box) or len(base.shape) != 1:
            raise ValueError(f"LayoutWrapper needs a 1-D Box observation space, got {base}")
        if any(par_env.observation_space(agent) != base for agent in agents):
            raise ValueError("LayoutWrapper needs the same observation space for all agents")
        self.n_agents = len(agents)
        self.critic_agents = self._check_critic_agents(critic_agents)
        self.obs_dim = int(base.shape[0])
        world_model = uses_world_model(algo)
        self.encoder = encoder if world_model else None
        self.context_dim = self._check_encoder(par_env, encoder) if world_model else 0
        self.spatial_dim = self._check_local(par_env, encoder) if algo == "wm-local" else 0
        self.layout = ObservationLayout(algo, self.obs_dim, self.critic_agents,
                                        self.context_dim, self.spatial_dim)
        # the one home of "map -> h" (sb3_ext.map_to_latent): every encoding goes through it
        self.map_to_h = MapToLatent.of(encoder) if world_model else None
        self.slices = self.layout.slices
        self.width = self.layout.width
        self._agents = agents
        # "mappo": the agents whose observations make up each row, own first, then the critic
        # block (row i: i, then i, i+1, ..., i-1), then index N (an all-zero row) as padding
        padding = np.full((self.n_agents, self.critic_agents - self.n_agents), self.n_agents)
        self._mappo_rows = np.concatenate(
            [np.arange(self.n_agents)[:, None], rotation_indices(self.n_agents), padding], axis=1)
        self._zero_row = np.zeros(self.obs_dim if padding.size else 0, np.float32)
        self._space = self._build_space(base)
        # "wm-mappo" only: leave h to the caller of take_pending (see the module docstring)
        self.defer_h = False
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []

    def _check_critic_agents(self, critic_agents: int | None) -> int:
        if critic_agents is None or self.algo != "mappo":
            return self.n_agents
        if (not isinstance(critic_agents, int) or isinstance(critic_agents, bool)
                or critic_agents < self.n_agents):
            raise ValueError(f"critic_agents must be an int >= the env's {self.n_agents} agents "
                             f"(or None), got {critic_agents!r}")
        return critic_agents

    def _check_encoder(self, par_env: ParallelEnv, encoder: MapEncoderLike | None) -> int:
        if encoder is None:
            raise ValueError(f"algo {self.algo!r} needs an encoder (a MapEncoderLike such as "
                             "wm_encoder.export.FrozenEncoder or "
                             "sb3_ext.representations.DownsampledMap)")
        check_map_encoder(encoder)
        state_space = getattr(par_env, "state_space", None)
        shape = getattr(state_space, "shape", None)
        if shape is None or len(shape) != 3 or shape[0] != shape[1] or shape[2] != 3:
            raise ValueError(f"algo {self.algo!r} needs an env with a square RGB state_space "
                             f"(S, S, 3), got {state_space}")
        if int(encoder.map_size) != int(shape[0]):
            raise ValueError(f"encoder map_size={encoder.map_size} does not match the env's "
                             f"state() size {shape[0]} (map_resolution); train or choose an "
                             "encoder for this map size")
        return int(encoder.latent_dim)

    def _check_local(self, par_env: ParallelEnv, encoder: MapEncoderLike) -> int:
        """F = the encoder's spatial_dim; ValueError without one or without observe_position."""
        spatial = check_spatial_encoder(encoder, "algo 'wm-local'")
        config = getattr(par_env.unwrapped, "config", None)
        if getattr(config, "observe_position", None) is not True:
            raise ValueError("algo 'wm-local' needs the env option observe_position=True: f is "
                             "sampled at the robot's position, the last two values of its "
                             "observation")
        return int(spatial.spatial_dim)

    def _build_space(self, base: gymnasium.spaces.Box) -> gymnasium.spaces.Box:
        low, high = base.low.astype(np.float32), base.high.astype(np.float32)
        if self.algo == "mappo":
            low, high = np.tile(low, self.critic_agents + 1), np.tile(high, self.critic_agents + 1)
        elif self.layout.world_model:
            unbounded = np.full(self.width - self.obs_dim, np.inf, np.float32)
            low, high = np.concatenate([low, -unbounded]), np.concatenate([high, unbounded])
        return gymnasium.spaces.Box(low, high, dtype=np.float32)

    def observation_space(self, agent: AgentID) -> gymnasium.spaces.Box:
        """The same Box object for every agent and every call."""
        self.env.observation_space(agent)  # the env's own check of the agent name
        return self._space

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[AgentID, np.ndarray], dict[AgentID, dict]]:
        """Reset the env; observations in this layout, infos untouched."""
        observations, infos = self.env.reset(seed=seed, options=options)
        return self._transform(observations), infos

    def step(self, actions: dict[AgentID, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Step the env; observations in this layout, everything else untouched."""
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        return self._transform(observations), rewards, terminations, truncations, infos

    def encode_state(self) -> np.ndarray:
        """The latent h (latent_dim,) float32 of the current scene.

        One `MapToLatent.encode_maps` call on its map (which checks the shape).
        """
        return self.map_to_h.encode_maps(self.env.state()[None])[0]

    def take_pending(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Take the ``(map, rows)`` pairs queued since the last call, oldest first.

        Only with ``defer_h``; the call empties the queue. Each map is (S, S, 3) and its rows
        (N, D + L), for "wm-local" (N, D + F + L): each observation this wrapper emitted still
        needs ``rows[:, D:] = h(map)`` (for "wm-local" ``[f | h]``, f sampled at the positions
        ``rows[:, D-2:D]``). The
        rows are the arrays whose rows are the agents' observations, so writing into them also fixes
        references to them (e.g. a ``terminal_observation`` in infos).
        """
        pending, self._pending = self._pending, []
        return pending

    def _transform(self, observations: dict[AgentID, np.ndarray]
                   ) -> dict[AgentID, np.ndarray]:
        if self.algo == "ippo":
            return observations
        if set(observations) != set(self._agents):
            raise ValueError(f"algo {self.algo!r} needs an observation for every possible "
                             f"agent at every step; got {sorted(observations)}")
        # one concatenate + reshape: a quarter of np.stack's cost for 20 small rows; the
        # reshape fails unless every observation has obs_dim values. A padded MAPPO critic
        # block gets one all-zero row more (index N), which its gather repeats.
        rows = [observations[agent] for agent in self._agents]
        if self._zero_row.size:
            rows.append(self._zero_row)
        local = np.concatenate(rows, dtype=np.float32).reshape(len(rows), self.obs_dim)
        if self.algo == "mappo":
            # row i: own observation, the rotation i, i+1, …, i-1, then padding: one gather
            flat = np.take(local, self._mappo_rows, axis=0).reshape(self.n_agents, -1)
        elif self.defer_h:
            flat = np.full((self.n_agents, self.width), np.nan, np.float32)
            flat[:, :self.obs_dim] = local
            self._pending.append((self.env.state(), flat))  # state() is already a fresh copy
        elif self.algo == "wm-local":
            h, f = self.map_to_h.encode_local(self.env.state()[None], local[:, -2:],
                                              np.zeros(self.n_agents, np.intp))
            flat = np.concatenate(
                [local, f, np.broadcast_to(h, (self.n_agents, self.context_dim))], axis=1)
        else:
            h = self.encode_state()
            flat = np.concatenate(
                [local, np.broadcast_to(h, (self.n_agents, self.context_dim))], axis=1)
        return dict(zip(self._agents, flat, strict=True))
