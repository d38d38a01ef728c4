"""The actor-only path of a trained agent: act and evaluate with any number of robots.

The critic only exists in training. MAPPO's critic input holds all N agents' observations, so
building the full training observation would tie evaluation to the training N; the actor reads
only the local observation (IPPO, MAPPO), ``[local | h]`` (WM-MAPPO) or ``[local | f | h]``
(WM-local, f sampled at the position the local observation carries), which exist for any N.
`ActorPolicy` therefore builds just the actor's input and runs just the actor part of a
`sb3_ext.policies.ThesisPolicy` (``mlp_extractor.forward_actor`` then ``action_net``), giving
the deterministic action ``tanh(mean)`` — what ``model.predict(obs, deterministic=True)``
returns on the full observation. For WM-MAPPO, h comes from the scene's global map through the
same `sb3_ext.map_to_latent.MapToLatent` as in training: one encoder call per step for the scene
(for WM-local `MapToLatent.encode_local`, which gives f from the same call).

`evaluate` plays whole ``mapf_env`` episodes with it through ``mapf_env.rollout.run_episode``
and returns each episode's team metrics.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.torch_layers import FlattenExtractor

import mapf_env
from mapf_env.rollout import run_episode
from sb3_ext.algos import check_algo, uses_world_model
from sb3_ext.extractors import FrozenEncoderExtractor
from sb3_ext.map_to_latent import MapEncoderLike, MapToLatent, check_spatial_encoder
from sb3_ext.policies import ThesisPolicy


class ActorPolicy:
    """Deterministic actor of a trained `ThesisPolicy` as a batch policy for any N.

    Args:
        model: a trained SB3 algorithm (e.g. ``PPO``) with a `ThesisPolicy`, or the policy.
        algo: the algo it was trained with (one of `sb3_ext.algos.ALGOS`).
        encoder: for "wm-mappo" and "wm-local", the `MapEncoderLike` / `MapToLatent` it was
            trained with (for "wm-local" with a spatial feature map);
            None takes the policy's `FrozenEncoderExtractor`'s. Ignored otherwise. For a run
            of `sb3_ext.training` this is the run's `MapToLatent` with its precision and h
            normalization (`sb3_ext.builder.run_map_to_latent`); `sb3_ext.loading.load_actor`
            builds exactly that from config.json, so prefer it to passing a bare encoder.

    Calling it with the (N, D) local observations of one scene (D = the env's local size; a
    wider array is cut to its first D columns, so the full training observation works too) and,
    for "wm-mappo" and "wm-local", the scene's global map ``env.state()`` (S, S, 3) returns
    (N, action_dim)
    float32 actions ``tanh(mean)``. Raises ValueError when the policy cannot be read this way.
    """

    def __init__(self, model: BaseAlgorithm | ThesisPolicy, algo: str,
                 encoder: MapEncoderLike | MapToLatent | None = None) -> None:
        policy = model.policy if isinstance(model, BaseAlgorithm) else model
        if not isinstance(policy, ThesisPolicy):
            raise ValueError(f"ActorPolicy needs a ThesisPolicy, got {type(policy).__name__}")
        self.algo = check_algo(algo)
        self.policy = policy
        start, stop = policy.mlp_extractor.actor_slice
        extractor = policy.pi_features_extractor
        if start != 0 or not isinstance(extractor, FlattenExtractor | FrozenEncoderExtractor):
            raise ValueError("ActorPolicy needs the actor to read the first features of an "
                             "identity features extractor (FlattenExtractor or "
                             f"FrozenEncoderExtractor); got actor_slice {(start, stop)} and "
                             f"{type(extractor).__name__}")
        self.context_dim = policy.context_dim
        self.map_to_h = self._encoder(encoder, extractor)
        self.spatial_dim = self.map_to_h.spatial_dim if self.algo == "wm-local" else 0
        self.obs_dim = stop - self.context_dim - self.spatial_dim
        if self.obs_dim < 1:
            raise ValueError(f"the actor reads {stop} features, fewer than h ({self.context_dim})"
                             f" and f ({self.spatial_dim}) of this encoder need")

    def _encoder(self, encoder: MapEncoderLike | MapToLatent | None,
                 extractor: Any) -> MapToLatent | None:
        if not uses_world_model(self.algo):
            if self.context_dim:
                raise ValueError(f"algo {self.algo!r} has no h but the policy has "
                                 f"context_dim={self.context_dim}: was it trained on wm-mappo?")
            return None
        if encoder is None:
            encoder = getattr(extractor, "map_to_h", None)
        if encoder is None:
            raise ValueError(f"algo {self.algo!r} needs the encoder: pass encoder= or build the "
                             "policy with a FrozenEncoderExtractor that holds it")
        map_to_h = MapToLatent.of(encoder)
        if self.algo == "wm-local":
            check_spatial_encoder(map_to_h, "algo 'wm-local'")
        if map_to_h.latent_dim != self.context_dim:
            raise ValueError(f"encoder latent_dim={map_to_h.latent_dim} differs from the "
                             f"policy's context_dim={self.context_dim}")
        return map_to_h

    def actor_input(self, observations: np.ndarray, state_map: np.ndarray | None = None
                    ) -> np.ndarray:
        """(N, `input_dim`) float32: local observations [, f] [, h of `state_map`]."""
        observations = np.asarray(observations, dtype=np.float32)
        if observations.ndim != 2 or observations.shape[1] < self.obs_dim:
            raise ValueError(f"observations must be (N, >= {self.obs_dim}), got "
                             f"{observations.shape}")
        local = observations[:, :self.obs_dim]
        if self.map_to_h is None:
            return np.ascontiguousarray(local)
        if state_map is None:
            raise ValueError(f"algo {self.algo!r} needs the scene's global map (env.state())")
        context = self.context_rows(np.asarray(state_map)[None], local,
                                    np.zeros(len(local), np.intp))
        return np.concatenate([local, context], axis=1)

    def context_rows(self, maps: np.ndarray, local: np.ndarray, scene: np.ndarray
                     ) -> np.ndarray:
        """(M, input_dim − obs_dim) float32: what follows each robot's local observation.

        For M robots of B scenes, `maps` (B, S, S, 3), `local` their (M, obs_dim) local
        observations and `scene` (M,) the index of each one's map: h of its map ("wm-mappo"),
        or ``[f | h]`` with f sampled at the position in its local observation's last two
        values ("wm-local"). One encoder call for all B maps.
        """
        if self.map_to_h is None:
            raise ValueError(f"algo {self.algo!r} has no world-model context")
        if self.algo == "wm-local":
            h, f = self.map_to_h.encode_local(maps, np.asarray(local)[:, -2:], scene)
            return np.concatenate([f, h[scene]], axis=1)
        return self.map_to_h.encode_maps(maps)[scene]

    @property
    def input_dim(self) -> int:
        """Width of the actor's input: obs_dim + spatial_dim + context_dim (``[local | f | h]``)."""
        return self.obs_dim + self.spatial_dim + self.context_dim

    def __call__(self, observations: np.ndarray, state_map: np.ndarray | None = None
                 ) -> np.ndarray:
        """(N, action_dim) float32 deterministic actions tanh(mean) of the actor."""
        return self.act_inputs(self.actor_input(observations, state_map))

    def act_inputs(self, inputs: np.ndarray, *, float64: bool = False) -> np.ndarray:
        """(M, action_dim) float32 tanh(mean) for precomputed actor inputs (M, `input_dim`).

        The rows may come from many scenes (``[local | h]`` rows built by the caller, e.g.
        one forward for all agents of B scenes). In float32 a row's action can change by
        about 1e-7 with the number of rows, because the CPU matmul kernels change with it.
        ``float64=True`` runs the same weights in double precision and rounds to float32 once
        at the end: a row's action then no longer depends on the other rows, except in the
        rare case where the double result sits within rounding of a float32 boundary. The
        double-precision copy of the actor is made once and remade whenever a parameter of
        the policy changes (`_float64_actor`), so the policy itself is never modified and
        evaluation does not pay for a cast of every weight on every call.
        """
        inputs = np.asarray(inputs)
        if inputs.ndim != 2 or inputs.shape[1] != self.input_dim:
            raise ValueError(f"inputs must be (M, {self.input_dim}) actor inputs, got "
                             f"{inputs.shape}")
        dtype = th.float64 if float64 else th.float32
        x = th.as_tensor(inputs, dtype=dtype, device=self.policy.device)
        with th.no_grad():
            if float64:  # forward_actor is the actor trunk on columns [0, input_dim) (checked)
                trunk, head = self._float64_actor()
                mean = head(trunk(x))
            else:
                mean = self.policy.action_net(self.policy.mlp_extractor.forward_actor(x))
        return th.tanh(mean).to(th.float32).cpu().numpy()

    def _float64_actor(self) -> tuple[th.nn.Module, th.nn.Module]:
        """Double-precision copies of the actor trunk and the action head, cached.

        The cache key is every parameter's and buffer's identity, storage and in-place
        version counter: an optimizer step, ``load_state_dict`` or a replaced module all
        change it, so the copies always hold the policy's current weights. The copies run
        the same modules' forward on the same weights cast to float64, so their output is
        bit for bit that of casting the weights on every call.
        """
        trunk, head = self.policy.mlp_extractor.actor, self.policy.action_net
        key = tuple((id(t), t.data_ptr(), t._version)
                    for module in (trunk, head)
                    for t in (*module.parameters(), *module.buffers()))
        cached = getattr(self, "_float64_cache", None)
        if cached is None or cached[0] != key:
            copies = tuple(copy.deepcopy(module).to(th.float64) for module in (trunk, head))
            cached = self._float64_cache = (key, copies)
        return cached[1]


def actor_policy(model: BaseAlgorithm | ThesisPolicy, algo: str,
                 encoder: MapEncoderLike | MapToLatent | None = None) -> ActorPolicy:
    """`ActorPolicy` of `model` (the same actor acts for any number of agents)."""
    return ActorPolicy(model, algo, encoder)


def evaluate(model: BaseAlgorithm | ThesisPolicy | ActorPolicy, algo: str, n_agents: int,
             seeds: Sequence[int], encoder: MapEncoderLike | MapToLatent | None = None,
             env_options: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """Play one deterministic episode per seed with `n_agents` robots; their team metrics.

    `env_options` are ``mapf_env.parallel_env`` options (not ``n_agents``). Each returned dict
    is ``mapf_env``'s end-of-episode ``metrics`` plus ``"seed"`` and ``"n_agents"``.
    """
    actor = model if isinstance(model, ActorPolicy) else ActorPolicy(model, algo, encoder)
    if actor.algo != check_algo(algo):
        raise ValueError(f"the ActorPolicy was built for {actor.algo!r}, not {algo!r}")
    options = dict(env_options or {})
    if "n_agents" in options:
        raise ValueError("give n_agents as evaluate's argument, not in env_options")
    env = mapf_env.parallel_env(n_agents=n_agents, **options)
    if actor.map_to_h is not None and actor.map_to_h.map_size != env.state_space.shape[0]:
        raise ValueError(f"encoder map_size={actor.map_to_h.map_size} does not match the "
                         f"env's map size {env.state_space.shape[0]}")

    def batch_policy(observations: np.ndarray) -> np.ndarray:
        # run_episode calls this right after reset/step, so env.state() is the same scene
        return actor(observations, env.state() if actor.map_to_h is not None else None)

    results = []
    for seed in seeds:
        metrics = dict(run_episode(env, batch_policy, int(seed)))
        results.append({**metrics, "seed": int(seed), "n_agents": n_agents})
    env.close()
    return results
