"""The actor-only path (sb3_ext.evaluate): any N, blind to the critic, equal to predict."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

import mapf_env
from sb3_ext.evaluate import ActorPolicy, actor_policy, evaluate
from sb3_ext.extractors import extractor_kwargs
from sb3_ext.map_to_latent import MapToLatent
from sb3_ext.observations import LayoutWrapper
from sb3_ext.policies import ThesisPolicy
from sb3_ext.representations import DownsampledMap
from sb3_ext.vec_env import make_mapf_vec_env

D = 14
N_TRAIN = 4
OPTIONS = {"max_cycles": 25}


def _trained(layout: str, map_to_h: MapToLatent | None = None) -> PPO:
    venv = make_mapf_vec_env(layout, N_TRAIN, 2, encoder=map_to_h, env_options=OPTIONS)
    kwargs: dict = {"obs_dim": D}
    if layout == "mappo":
        kwargs["critic_slice"] = venv.slices["critic"]
    if layout == "wm-mappo":
        kwargs.update(context_dim=venv.context_dim, **extractor_kwargs(map_to_h))
    model = PPO(ThesisPolicy, venv, n_steps=32, batch_size=128, n_epochs=2, seed=0,
                policy_kwargs=kwargs, device="cpu")
    model.learn(total_timesteps=2 * 32 * venv.num_envs)
    venv.close()
    return model


@pytest.fixture(scope="module")
def mappo() -> PPO:
    return _trained("mappo")


def _local_observations(n_agents: int, seed: int) -> np.ndarray:
    env = mapf_env.parallel_env(n_agents=n_agents, **OPTIONS)
    observations, _ = env.reset(seed=seed)
    return np.stack([observations[a] for a in env.possible_agents])


def test_actor_acts_on_any_n_and_ignores_the_other_agents(mappo: PPO) -> None:
    actor = actor_policy(mappo, "mappo")
    many = _local_observations(20, seed=1)
    alone = actor(many[:1])
    for n_agents in (2, 7, 20):
        actions = actor(_local_observations(n_agents, seed=n_agents))
        assert actions.shape == (n_agents, 2) and actions.dtype == np.float32
        assert np.all(np.abs(actions) <= 1.0)
        # agent 0's action beside n_agents - 1 agents of two other scenes: with the same N,
        # bit for bit; across N up to float rounding (CPU matmul kernels change with the
        # batch size, as the frozen encoder's do)
        first, second = (np.concatenate([many[:1], _local_observations(n_agents, seed)[1:]])
                         for seed in (100 + n_agents, 200 + n_agents))
        np.testing.assert_array_equal(actor(first)[0], actor(second)[0])
        np.testing.assert_allclose(actor(first)[:1], alone, rtol=0, atol=1e-6)
    np.testing.assert_allclose(actor(many)[5], actor(many[[5, 0, 9]])[0], rtol=0, atol=1e-6)
    for n_agents in (2, 7, 20):
        results = evaluate(actor, "mappo", n_agents, seeds=[0, 1])
        assert [r["seed"] for r in results] == [0, 1]
        assert all(r["n_agents"] == n_agents and "episode_success" in r for r in results)
    assert evaluate(mappo, "mappo", 3, [5]) == evaluate(actor, "mappo", 3, [5])  # deterministic


def test_mappo_action_ignores_the_critic_part_and_equals_predict(mappo: PPO) -> None:
    env = LayoutWrapper(mapf_env.parallel_env(n_agents=N_TRAIN, **OPTIONS), "mappo")
    observations, _ = env.reset(seed=3)
    full = np.stack([observations[a] for a in env.possible_agents])
    assert full.shape == (N_TRAIN, D + N_TRAIN * D)
    expected, _ = mappo.predict(full, deterministic=True)
    perturbed = full.copy()
    perturbed[:, D:] += np.random.default_rng(0).normal(0, 5.0, perturbed[:, D:].shape)
    np.testing.assert_array_equal(mappo.predict(perturbed, deterministic=True)[0], expected)
    critic = mappo.policy.predict_values(mappo.policy.obs_to_tensor(full)[0])
    critic_perturbed = mappo.policy.predict_values(mappo.policy.obs_to_tensor(perturbed)[0])
    assert not np.allclose(critic.detach().numpy(), critic_perturbed.detach().numpy())
    actor = ActorPolicy(mappo, "mappo")
    np.testing.assert_allclose(actor(full[:, :D]), expected, rtol=0, atol=1e-6)
    np.testing.assert_allclose(actor(full), expected, rtol=0, atol=1e-6)  # cut to local


def test_wm_mappo_actor_equals_predict_and_runs_on_any_n() -> None:
    map_to_h = MapToLatent(DownsampledMap(cells=4))
    model = _trained("wm-mappo", map_to_h)
    env = LayoutWrapper(mapf_env.parallel_env(n_agents=N_TRAIN, **OPTIONS), "wm-mappo",
                        map_to_h)
    observations, _ = env.reset(seed=2)
    full = np.stack([observations[a] for a in env.possible_agents])
    expected, _ = model.predict(full, deterministic=True)
    actor = ActorPolicy(model, "wm-mappo")  # the encoder comes from the policy's extractor
    assert actor.map_to_h is map_to_h
    np.testing.assert_allclose(actor(full[:, :D], env.state()), expected, rtol=0, atol=1e-6)
    for n_agents in (2, 9):
        results = evaluate(model, "wm-mappo", n_agents, seeds=[0])
        assert len(results) == 1 and results[0]["n_agents"] == n_agents
    with pytest.raises(ValueError, match="global map"):
        actor(full[:, :D])


def test_errors(mappo: PPO) -> None:
    with pytest.raises(ValueError, match=r"needs the encoder"):
        ActorPolicy(mappo, "wm-mappo")
    with pytest.raises(ValueError, match="n_agents"):
        evaluate(mappo, "mappo", 2, [0], env_options={"n_agents": 3})
    with pytest.raises(ValueError, match=r"\(N, >= 14\)"):
        ActorPolicy(mappo, "mappo")(np.zeros((3, 5), np.float32))
    with pytest.raises(ValueError, match="algo must be one of"):
        ActorPolicy(mappo, "qmix")


def _float64_by_hand(policy: ThesisPolicy, inputs: np.ndarray) -> np.ndarray:
    """tanh(mean) of the actor with its weights cast to float64 on the spot (the reference)."""
    trunk, head = policy.mlp_extractor.actor, policy.action_net
    x = torch.as_tensor(inputs, dtype=torch.float64)
    with torch.no_grad():
        for module in (trunk, head):
            weights = {name: t.to(torch.float64) for name, t in module.named_parameters()}
            x = torch.func.functional_call(module, weights, (x,))
    return torch.tanh(x).to(torch.float32).numpy()


def test_float64_actor_is_cached_and_follows_the_weights(mappo: PPO) -> None:
    actor = ActorPolicy(mappo, "mappo")
    inputs = np.concatenate([_local_observations(20, seed) for seed in (1, 2)])
    reference = _float64_by_hand(actor.policy, inputs)
    np.testing.assert_array_equal(actor.act_inputs(inputs, float64=True), reference)
    copies = actor._float64_actor()
    assert actor._float64_actor() is copies  # made once, not on every call
    assert all(p.dtype == torch.float64 for m in copies for p in m.parameters())
    assert actor.policy.action_net.weight.dtype == torch.float32  # the policy is untouched
    weight = actor.policy.action_net.weight
    saved = weight.detach().clone()
    with torch.no_grad():  # an in-place update, as an optimizer step makes
        weight.mul_(-1.5)
    changed = actor.act_inputs(inputs, float64=True)
    assert actor._float64_actor() is not copies
    assert not np.allclose(changed, reference, atol=1e-3)
    np.testing.assert_array_equal(changed, _float64_by_hand(actor.policy, inputs))
    with torch.no_grad():
        weight.copy_(saved)  # leave the module-scoped model as it was
