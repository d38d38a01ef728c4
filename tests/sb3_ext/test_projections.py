"""Learned projections of f and h (PPOConfig.f_projection / h_projection, sb3_ext.networks).

The trunk's computation with them, by hand; the default's state dict as it was before they
existed; PPO training moving their weights but not the frozen encoder's; a trained run loading
through `load_actor` and acting as the trained model; bad values refused.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3.common.callbacks import BaseCallback
from torch.nn import functional

import mapf_env
from sb3_ext import training
from sb3_ext.builder import build_policy, load_run_encoder, policy_kwargs
from sb3_ext.config import PPOConfig
from sb3_ext.loading import load_actor
from sb3_ext.networks import ThesisTrunk
from sb3_ext.observations import layout_slices
from sb3_ext.runs import StoredLayout
from sb3_ext.training import train

N = 3
SMALL_MAP = 16  # the map size of conftest's encoder_file: latent_dim 8, spatial_dim 8
ROLLOUT = 16 * N  # n_steps=16, one scene: one PPO update


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread() -> Iterator[None]:
    """Tiny networks: one torch thread is fastest, and the machine's cores may be busy."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _layout(algo: str, obs_dim: int, context_dim: int, spatial_dim: int) -> StoredLayout:
    slices = layout_slices(algo, obs_dim, 20, context_dim, spatial_dim)
    return StoredLayout(slices["actor"].stop, obs_dim, context_dim, slices, spatial_dim)


def _leaky(x: torch.Tensor) -> torch.Tensor:
    return functional.leaky_relu(x, 0.01)


def test_the_trunk_projects_f_and_h_as_documented() -> None:
    torch.manual_seed(0)
    local, f_dim, h_dim, k_f, k_h, width = 16, 10, 6, 3, 2, 24
    trunk = ThesisTrunk(local + f_dim, h_dim, width, spatial_dim=f_dim, spatial_projection=k_f,
                        context_projection=k_h)
    assert trunk.in_dim == local + f_dim + h_dim  # the observation is the same as without
    assert trunk.embed_in_dim == local + k_f  # fc1 reads [local | P_f f]
    assert (trunk.fc1.out_features, trunk.out_dim) == (width - k_h, width)
    assert trunk.spatial_proj.weight.shape == (k_f, f_dim) and trunk.spatial_proj.bias is None
    assert trunk.context_proj.weight.shape == (k_h, h_dim) and trunk.context_proj.bias is None
    x = torch.randn(5, trunk.in_dim)
    obs, f, h = x[:, :local], x[:, local:local + f_dim], x[:, local + f_dim:]
    embedded = _leaky(trunk.fc1(torch.cat([obs, f @ trunk.spatial_proj.weight.T], dim=1)))
    z = torch.cat([embedded, h @ trunk.context_proj.weight.T], dim=1)
    expected = _leaky(trunk.fc3(_leaky(trunk.fc2(z))) + z)
    torch.testing.assert_close(trunk(x), expected, rtol=1e-6, atol=1e-6)
    # each projection alone: wm-mappo's h (no f), wm-local's f with h as it is
    only_h = ThesisTrunk(14, h_dim, width, context_projection=k_h)
    assert (only_h.embed_in_dim, only_h.out_dim, only_h.spatial_proj) == (14, width, None)
    only_f = ThesisTrunk(local + f_dim, h_dim, width, spatial_dim=f_dim, spatial_projection=k_f)
    assert (only_f.embed_in_dim, only_f.embed_dim, only_f.out_dim) == (local + k_f, h_dim,
                                                                       2 * h_dim)
    assert only_f.context_proj is None
    # f reaches the trunk only through P_f: a change of f in P_f's null space changes nothing
    weight = only_f.spatial_proj.weight.detach()
    null = torch.linalg.svd(weight, full_matrices=True).Vh[k_f:]  # (f_dim - k_f, f_dim)
    moved = x.clone()
    moved[:, local:local + f_dim] += 3.0 * null[0]
    torch.testing.assert_close(only_f(moved), only_f(x), rtol=1e-5, atol=1e-5)


def test_the_policy_trunks_read_obs_dim_plus_k() -> None:
    local, f_dim, h_dim = 16, 128, 64
    layout = _layout("wm-local", local, h_dim, f_dim)
    config = PPOConfig(algo="wm-local", encoder_path="e.pt", f_projection=8, h_projection=4)
    kwargs = policy_kwargs(config, layout)
    assert (kwargs["spatial_dim"], kwargs["spatial_projection"],
            kwargs["context_projection"]) == (f_dim, 8, 4)
    policy = build_policy(config, layout)
    for trunk in (policy.mlp_extractor.actor, policy.mlp_extractor.critic):
        assert trunk.in_dim == local + f_dim + h_dim
        assert trunk.fc1.weight.shape == (128 - 4, local + 8)
        assert trunk.fc2.weight.shape == (128, 128)
    assert policy.context_dim == h_dim  # the raw h's size: what ActorPolicy checks encoders by
    mappo_h = build_policy(PPOConfig(algo="wm-mappo", encoder_path="e.pt", h_projection=4),
                           _layout("wm-mappo", 14, h_dim, 0))
    assert mappo_h.mlp_extractor.actor.fc1.weight.shape == (124, 14)
    assert mappo_h.mlp_extractor.actor.context_proj.weight.shape == (4, h_dim)


def test_without_projections_the_state_dict_is_the_one_of_existing_runs() -> None:
    """Names and shapes of a default wm-local policy, as every run trained so far stored them."""
    trunk = {"fc1.weight": (64, 144), "fc1.bias": (64,), "fc2.weight": (128, 128),
             "fc2.bias": (128,), "fc3.weight": (128, 128), "fc3.bias": (128,)}
    expected = {f"mlp_extractor.{part}.{name}": shape for part in ("actor", "critic")
                for name, shape in trunk.items()}
    expected |= {"action_net.weight": (2, 128), "action_net.bias": (2,),
                 "log_std_net.weight": (2, 128), "log_std_net.bias": (2,),
                 "value_net.weight": (1, 128), "value_net.bias": (1,)}
    config = PPOConfig(algo="wm-local", encoder_path="e.pt")
    layout = _layout("wm-local", 16, 64, 128)
    assert not {"spatial_dim", "spatial_projection", "context_projection"} & set(
        policy_kwargs(config, layout))  # the kwargs (and SB3's stored ones) are unchanged
    state = build_policy(config, layout).state_dict()
    assert {name: tuple(value.shape) for name, value in state.items()} == expected


@pytest.mark.parametrize("changes, message", [
    ({"f_projection": 8}, r"f_projection applies to algo 'wm-local' only .*got algo 'ippo'"),
    ({"algo": "wm-mappo", "f_projection": 8},
     r"f_projection applies to algo 'wm-local' only .*got algo 'wm-mappo'"),
    ({"algo": "mappo", "h_projection": 8},
     r"h_projection applies to algos 'wm-mappo' and 'wm-local' only .*got algo 'mappo'"),
    ({"algo": "wm-local", "f_projection": 0}, r"f_projection=0 is out of range; allowed \[1, "),
    ({"algo": "wm-local", "h_projection": -2}, r"h_projection=-2 is out of range; allowed \[1,"),
    ({"algo": "wm-local", "f_projection": 2.5}, r"f_projection must be an int or None, got 2.5"),
    ({"algo": "wm-mappo", "h_projection": True}, r"h_projection must be an int or None"),
    ({"algo": "wm-mappo", "h_projection": 128},
     r"h_projection=128 is out of range; allowed \[1, 127\] \(below width=128\)"),
])
def test_bad_projections_are_refused_naming_the_field(changes: dict, message: str) -> None:
    encoder = {"encoder_path": "e.pt"} if changes.get("algo", "ippo").startswith("wm") else {}
    with pytest.raises(ValueError, match=message):
        PPOConfig(**encoder, **changes)


def test_a_projection_wider_than_f_is_refused_naming_f_projection() -> None:
    config = PPOConfig(algo="wm-local", encoder_path="e.pt", f_projection=129)
    with pytest.raises(ValueError, match=r"f_projection=129 is out of range; allowed \[1, 128\]"):
        policy_kwargs(config, _layout("wm-local", 16, 64, 128))
    with pytest.raises(ValueError, match=r"spatial_projection=4 is out of range; allowed"):
        ThesisTrunk(20, 8, spatial_dim=3, spatial_projection=4)
    with pytest.raises(ValueError, match="context_projection needs a context"):
        ThesisTrunk(14, 0, context_projection=4)


class _Snapshots(BaseCallback):
    """The policy's and the frozen encoder's weights before PPO's first update and after.

    `encoders` collects the frozen encoders training loads (see `projected_runs`).
    """

    def __init__(self, encoders: list) -> None:
        super().__init__()
        self.encoders = encoders

    def _encoder(self) -> torch.nn.Module:
        (frozen,) = self.encoders  # the one this run loaded
        return frozen.encoder

    def _on_training_start(self) -> None:
        self.before = _weights(self.model.policy)
        self.encoder_before = _weights(self._encoder())

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self.policy = self.model.policy
        self.after = _weights(self.model.policy)
        self.grads = {name: p.grad for name, p in self.model.policy.named_parameters()}
        encoder = self._encoder()
        self.encoder_after = _weights(encoder)
        self.encoder_grads = [p.grad for p in encoder.parameters()]
        self.encoder_trainable = [p.requires_grad for p in encoder.parameters()]


def _weights(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {name: value.detach().clone() for name, value in module.state_dict().items()}


def _options(algo: str) -> dict:
    return {"max_cycles": 16, "map_resolution": SMALL_MAP,
            **({"observe_position": True} if algo == "wm-local" else {})}


@pytest.fixture(scope="module")
def projected_runs(tmp_path_factory: pytest.TempPathFactory, encoder_file: Path
                   ) -> dict[str, tuple[Path, _Snapshots]]:
    """wm-local with f and h projected, wm-mappo with h projected: one PPO update each."""
    root = tmp_path_factory.mktemp("projected")
    out = {}
    for algo, projections in (("wm-local", {"f_projection": 3, "h_projection": 4}),
                              ("wm-mappo", {"h_projection": 4})):
        config = PPOConfig(algo=algo, n_agents=N, n_envs=1, n_steps=16, total_steps=ROLLOUT,
                           checkpoint_every=0, env_options=_options(algo),
                           encoder_path=str(encoder_file), **projections)
        encoders: list = []

        def recording(config: PPOConfig, encoders: list = encoders) -> object:
            encoders.append(load_run_encoder(config))
            return encoders[-1]

        snapshots = _Snapshots(encoders)
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(training, "load_run_encoder", recording)
            train(config, root / algo, progress_bar=False, callbacks=[snapshots])
        out[algo] = (root / algo, snapshots)
    return out


@pytest.mark.parametrize("algo", ["wm-local", "wm-mappo"])
def test_ppo_trains_the_projections_and_not_the_encoder(
        algo: str, projected_runs: dict[str, tuple[Path, _Snapshots]]) -> None:
    _, snapshots = projected_runs[algo]
    names = [f"mlp_extractor.{part}.{module}.weight" for part in ("actor", "critic")
             for module in (("spatial_proj", "context_proj") if algo == "wm-local"
                            else ("context_proj",))]
    for name in names:
        gradient = snapshots.grads[name]
        assert gradient is not None and torch.count_nonzero(gradient) > 0, name
        assert not torch.equal(snapshots.before[name], snapshots.after[name]), name
    assert snapshots.encoder_after.keys() == snapshots.encoder_before.keys()
    assert len(snapshots.encoder_after) > 0
    for name, value in snapshots.encoder_before.items():
        assert torch.equal(value, snapshots.encoder_after[name]), name
    assert snapshots.encoder_grads and all(g is None for g in snapshots.encoder_grads)
    assert not any(snapshots.encoder_trainable)


@pytest.mark.parametrize("algo", ["wm-local", "wm-mappo"])
def test_a_projected_run_loads_and_acts_as_the_trained_model(
        algo: str, projected_runs: dict[str, tuple[Path, _Snapshots]]) -> None:
    run, snapshots = projected_runs[algo]
    loaded = load_actor(run)
    trunk = loaded.actor.policy.mlp_extractor.actor
    assert (trunk.context_proj is not None) and ((trunk.spatial_proj is not None)
                                                 == (algo == "wm-local"))
    trained = snapshots.policy
    for name, value in trained.state_dict().items():
        torch.testing.assert_close(loaded.actor.policy.state_dict()[name], value, rtol=0,
                                   atol=0)
    for n_agents, seed in ((N, 5), (7, 6)):
        env = mapf_env.parallel_env(n_agents=n_agents, **_options(algo))
        observations, _ = env.reset(seed=seed)
        local = np.stack([observations[a] for a in env.possible_agents])
        actions = loaded.actor(local, env.state())
        # the trained model's own deterministic actions (SB3's predict) on the same inputs
        inputs = loaded.actor.actor_input(local, env.state())
        expected, _ = trained.predict(inputs, deterministic=True)
        np.testing.assert_array_equal(actions, expected)
        assert actions.shape == (n_agents, 2) and np.abs(actions).max() > 0
