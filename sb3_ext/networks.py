"""The thesis policy network (§5.2, Fig 5.2) as an SB3 ``mlp_extractor``.

One trunk (:class:`ThesisTrunk`) reads ``[obs | h]`` (``h``: the world-model context, possibly
absent) and computes::

    e  = act(fc1(obs))                  # obs -> W, W = dim(h)
    z  = [e | h]                        # width 2W (W when there is no h)
    x2 = act(fc2(z))                    # 2nd layer, same width
    y  = act(fc3(x2) + z)               # 3rd layer; residual from the 2nd layer's input (z)
                                        # added before the 3rd layer's activation

This is the one reading of "two more layers of the same width with a residual connection from
the 2nd layer's input to before the 3rd layer's activation" used here: the skip spans both
layers, as in a ResNet basic block. The activation is LeakyReLU (slope 0.01) by default.

**Learned projections of f and h** (ours; ``sb3_ext.config.PPOConfig.f_projection`` and
``h_projection``). The world-model inputs may enter the trunk through a learned linear map to
a few values (no bias: the normalized features are centred and the next layer has one),
trained with the policy while the encoder stays frozen:

- ``spatial_projection = k`` ("wm-local"'s f, the last ``spatial_dim`` values of the obs
  part): ``obs = [local | f]`` becomes ``[local | P_f f]``, so ``fc1`` reads
  ``obs_dim − spatial_dim + k`` values. Why: 128 channels of f next to a 16-value local
  observation swamp it, and ``wm-local`` learned worse than IPPO with them.
- ``context_projection = k`` (h): ``z = [e | P_h h]``, and ``fc1`` maps obs to ``width − k``
  so that ``fc2``/``fc3`` keep the hidden width ``width`` (128 by default, every variant's).

Both act on the features as the env wrote them, i.e. after the h and f normalization
(`sb3_ext.latent_normalization`). Without a projection (None, the default) the trunk has
exactly the modules, parameter names and computations it had before they existed.

**Capacity matching without h** (IPPO, MAPPO): ``fc1`` maps obs to ``width`` and there is
nothing to concatenate, so ``fc2``/``fc3`` have width ``width``. The default ``width = 128 =
2·dim(h)`` (``sb3_ext.config.PPOConfig.width``) gives the no-h trunk the hidden width of
WM-MAPPO's post-concat layers, so the three variants differ in their input only: with the
default 14-dim observation and dim(h) = 64 a trunk has 34,944 parameters without h and 33,984
with it. (``width = dim(h)`` would instead match only the obs path and give IPPO/MAPPO a
quarter of WM-MAPPO's fc2/fc3 weights, confounding "has h" with "is bigger".)

:class:`ThesisMlpExtractor` holds two such trunks, one for the actor and one for the critic, with
no sharing (SB3's ``MlpExtractor`` contract: ``latent_dim_pi``, ``latent_dim_vf``, ``forward``,
``forward_actor``, ``forward_critic``). Each trunk reads its own contiguous slice of the
features vector (the flat observation under SB3's default ``FlattenExtractor``), so a
centralized critic can read a part the actor never sees. The critic's value layer
("one more FC → value") is SB3's ``value_net``; the actor's mean and log-std heads come from
:meth:`sb3_ext.distributions.TanhNormal.proba_distribution_net`.
"""

from __future__ import annotations

import inspect

import torch as th
from torch import nn

FeatureSlice = tuple[int, int]
"""A ``(start, stop)`` index range into the last axis of the features."""


def as_feature_slice(index_range: FeatureSlice | slice) -> FeatureSlice:
    """``(start, stop)`` from a pair or from a step-1 ``slice`` (as ``layout_slices`` gives)."""
    if isinstance(index_range, slice):
        if index_range.step not in (None, 1) or index_range.stop is None:
            raise ValueError(f"need a contiguous slice with a stop, got {index_range}")
        return (index_range.start or 0, index_range.stop)
    start, stop = index_range
    return (int(start), int(stop))


class ThesisTrunk(nn.Module):
    """Fig 5.2 trunk: ``fc1`` on obs, concat with ``h``, two layers with a residual skip.

    Args:
        obs_dim: size of the obs part (the first ``obs_dim`` inputs).
        context_dim: size of ``h`` (the last ``context_dim`` inputs); 0 when there is none.
        width: output width of ``fc1`` when ``context_dim == 0``; ignored otherwise, since
            the thesis maps obs to ``dim(h)`` (but see `context_projection`).
        activation_fn: activation class, instantiated once per layer.
        spatial_dim: how many of the obs part's last values are f ("wm-local"); read only
            with `spatial_projection`.
        spatial_projection: None, or k: f enters ``fc1`` through a learned linear map to k
            values (``spatial_proj``), 1 <= k <= spatial_dim.
        context_projection: None, or k: h enters ``z`` through a learned linear map to k
            values (``context_proj``), 1 <= k < width; ``fc1`` then maps obs to
            ``width − k``, so ``fc2``/``fc3`` are ``width`` wide.

    The input is always ``[obs | h]`` of ``obs_dim + context_dim`` values: the projections
    live inside the trunk, so the observation (and the actor-only evaluation path) is the
    same with them as without.
    """

    def __init__(
        self,
        obs_dim: int,
        context_dim: int = 0,
        width: int = 128,
        activation_fn: type[nn.Module] = nn.LeakyReLU,
        *,
        spatial_dim: int = 0,
        spatial_projection: int | None = None,
        context_projection: int | None = None,
    ) -> None:
        super().__init__()
        if obs_dim <= 0 or context_dim < 0 or width <= 0:
            raise ValueError(
                f"need obs_dim > 0, context_dim >= 0, width > 0; "
                f"got {obs_dim}, {context_dim}, {width}"
            )
        _check_projections(obs_dim, context_dim, width, spatial_dim, spatial_projection,
                           context_projection)
        self.obs_dim = obs_dim
        self.context_dim = context_dim
        self.spatial_dim = spatial_dim if spatial_projection else 0
        # modules only where a projection is asked for: without one the state dict is the
        # same as before projections existed (runs trained then load with strict=True)
        self.spatial_proj = (nn.Linear(spatial_dim, spatial_projection, bias=False)
                             if spatial_projection else None)
        self.context_proj = (nn.Linear(context_dim, context_projection, bias=False)
                             if context_projection else None)
        projected_context = context_projection or context_dim
        if context_projection:
            self.embed_dim = width - context_projection
        else:
            self.embed_dim = context_dim if context_dim > 0 else width
        self.out_dim = self.embed_dim + projected_context
        embed_in = obs_dim - self.spatial_dim + (spatial_projection or 0)
        self.fc1 = nn.Linear(embed_in, self.embed_dim)
        self.fc2 = nn.Linear(self.out_dim, self.out_dim)
        self.fc3 = nn.Linear(self.out_dim, self.out_dim)
        self.act1, self.act2, self.act3 = (_in_place(activation_fn) for _ in range(3))

    @property
    def in_dim(self) -> int:
        """Expected size of the input's last axis, ``obs_dim + context_dim``."""
        return self.obs_dim + self.context_dim

    @property
    def embed_in_dim(self) -> int:
        """What ``fc1`` reads: ``obs_dim``, with f replaced by its projection when projected."""
        return self.fc1.in_features

    def forward(self, x: th.Tensor) -> th.Tensor:
        """Map ``[obs | h]`` of shape ``(..., in_dim)`` to a latent of shape ``(..., out_dim)``."""
        if x.shape[-1] != self.in_dim:
            raise ValueError(f"expected last axis {self.in_dim}, got shape {tuple(x.shape)}")
        # Activations and the residual add work in place on each layer's fresh output (a
        # Linear's backward needs its input, not its output): same values and gradients as
        # the out-of-place form, without allocating and streaming through another
        # (batch, width) tensor per op, which is a few % of a 10k-row PPO minibatch.
        obs = x[..., : self.obs_dim]
        if self.spatial_proj is not None:
            split = self.obs_dim - self.spatial_dim
            obs = th.cat((obs[..., :split], self.spatial_proj(obs[..., split:])), dim=-1)
        embedded = self.act1(self.fc1(obs))
        if self.context_dim:
            context = x[..., self.obs_dim :]
            if self.context_proj is not None:
                context = self.context_proj(context)
            z = th.cat((embedded, context), dim=-1)
        else:
            z = embedded
        return self.act3(self.fc3(self.act2(self.fc2(z))).add_(z))


class ThesisMlpExtractor(nn.Module):
    """Separate actor and critic :class:`ThesisTrunk`, each reading a slice of the features.

    Slices are ``(start, stop)`` pairs or step-1 ``slice`` objects.

    Args:
        features_dim: size of the features vector SB3 passes in.
        obs_dim: size of the actor's local obs.
        context_dim: size of ``h``, right after the obs in the actor slice; 0 for none.
        width: trunk width when there is no ``h`` (see :class:`ThesisTrunk`).
        actor_slice: ``(start, stop)`` the actor reads, laid out ``[obs | h]``; default
            ``(0, obs_dim + context_dim)``.
        critic_slice: ``(start, stop)`` the critic reads. ``None``: the actor's slice, with
            the same ``[obs | h]`` trunk. Otherwise the slice is read as one plain input (no
            ``h`` split, no projections) by a trunk of width ``width``, e.g. a centralized
            critic's input.
        activation_fn: activation class of both trunks.
        spatial_dim, spatial_projection, context_projection: the learned projections of f
            and h (see :class:`ThesisTrunk`), in the actor's trunk and in the critic's when
            it reads the actor's slice; None: no projection.
    """

    def __init__(
        self,
        features_dim: int,
        obs_dim: int,
        context_dim: int = 0,
        width: int = 128,
        actor_slice: FeatureSlice | slice | None = None,
        critic_slice: FeatureSlice | slice | None = None,
        activation_fn: type[nn.Module] = nn.LeakyReLU,
        *,
        spatial_dim: int = 0,
        spatial_projection: int | None = None,
        context_projection: int | None = None,
    ) -> None:
        super().__init__()
        projections = {"spatial_dim": spatial_dim, "spatial_projection": spatial_projection,
                       "context_projection": context_projection}
        actor_slice = (0, obs_dim + context_dim) if actor_slice is None else actor_slice
        actor_slice = as_feature_slice(actor_slice)
        _check_slice("actor_slice", actor_slice, features_dim)
        if actor_slice[1] - actor_slice[0] != obs_dim + context_dim:
            raise ValueError(
                f"actor_slice {actor_slice} must span obs_dim + context_dim = "
                f"{obs_dim + context_dim} features"
            )
        self.actor_slice: FeatureSlice = actor_slice
        self.actor = ThesisTrunk(obs_dim, context_dim, width, activation_fn, **projections)
        if critic_slice is None:
            self.critic_slice: FeatureSlice = actor_slice
            self.critic = ThesisTrunk(obs_dim, context_dim, width, activation_fn, **projections)
        else:
            critic_slice = as_feature_slice(critic_slice)
            _check_slice("critic_slice", critic_slice, features_dim)
            self.critic_slice = critic_slice
            critic_dim = critic_slice[1] - critic_slice[0]
            self.critic = ThesisTrunk(critic_dim, 0, width, activation_fn)
        self.latent_dim_pi = self.actor.out_dim
        self.latent_dim_vf = self.critic.out_dim

    def forward(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Return ``(latent_pi, latent_vf)``."""
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        """Actor latent from the actor slice of ``features``."""
        start, stop = self.actor_slice
        return self.actor(features[..., start:stop])

    def forward_critic(self, features: th.Tensor) -> th.Tensor:
        """Critic latent from the critic slice of ``features``."""
        start, stop = self.critic_slice
        return self.critic(features[..., start:stop])


def _in_place(activation_fn: type[nn.Module]) -> nn.Module:
    """``activation_fn(inplace=True)`` when the class takes ``inplace``, else ``activation_fn()``.

    Classes that take ``inplace`` include LeakyReLU, ReLU and ELU.
    """
    if "inplace" in inspect.signature(activation_fn).parameters:
        return activation_fn(inplace=True)
    return activation_fn()


def _check_slice(name: str, index_range: FeatureSlice, features_dim: int) -> None:
    if not 0 <= index_range[0] < index_range[1] <= features_dim:
        raise ValueError(
            f"{name} must be (start, stop) with 0 <= start < stop <= {features_dim}, "
            f"got {index_range}"
        )


def _check_projections(obs_dim: int, context_dim: int, width: int, spatial_dim: int,
                       spatial_projection: int | None, context_projection: int | None) -> None:
    """ValueError naming the argument when a projection's size is outside what it allows."""
    for name, value in (("spatial_projection", spatial_projection),
                        ("context_projection", context_projection)):
        if value is not None and (not isinstance(value, int) or isinstance(value, bool)
                                  or value < 1):
            raise ValueError(f"{name} must be None or an int >= 1, got {value!r}")
    if spatial_projection is not None:
        if not 1 <= spatial_dim < obs_dim:
            raise ValueError(f"spatial_projection needs 1 <= spatial_dim < obs_dim (f is the "
                             f"obs part's last spatial_dim values), got spatial_dim="
                             f"{spatial_dim}, obs_dim={obs_dim}")
        if spatial_projection > spatial_dim:
            raise ValueError(f"spatial_projection={spatial_projection} is out of range; "
                             f"allowed [1, {spatial_dim}] (spatial_dim, the size of f)")
    if context_projection is not None:
        if context_dim < 1:
            raise ValueError("context_projection needs a context (context_dim >= 1), got "
                             f"context_dim={context_dim}")
        if context_projection >= width:
            raise ValueError(f"context_projection={context_projection} is out of range; "
                             f"allowed [1, {width - 1}] (below width={width}: fc1 maps the "
                             "observation to width - context_projection)")
