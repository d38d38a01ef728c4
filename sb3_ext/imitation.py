"""Imitation warm start: PPO starts from a classical controller's behaviour, learned by DAgger.

PPO from a random policy learns to arrive long before it learns to give way; within a few
million agent-steps it stalls well below what the sensor-only ORCA does with the same LIDAR
(docs/training.md, "Training robots that avoid each other"). The field's answer (CADRL,
CrowdNav's SARL) is to start reinforcement learning from a policy imitating ORCA. With
``PPOConfig.imitation_teacher`` a fresh run does that before its first PPO update:

1. **Demonstrations.** The training env itself (the same scenes, rewards and wrappers PPO
   will see) is driven for ``imitation_steps`` agent-steps by the teacher, which labels every
   robot's observation with its action. The teacher reads only what the policy reads: the
   robot's own observation (``"orca-sensor"``: `mapf_env.orca.sensed.SensorOrcaController`,
   which keeps the previous scan; ``"heuristic"``: `mapf_env.heuristic.HeuristicController`).
2. **DAgger** (Ross, Gordon & Bagnell 2011). Rounds 2 ... ``imitation_rounds`` are driven by
   the policy being trained (deterministic actions) and labelled by the teacher on the states
   the policy itself reaches, so that the imitation learns to recover from its own mistakes;
   the teacher's tracker is told the actions that were really applied.
3. **Fit** after every round, on all samples so far: the actor's mean action ``tanh(mean)``
   to the teacher's action (mean squared error; the pre-tanh mean kept within `MEAN_BOUND`),
   its log-std head to ``imitation_log_std``
   (the exploration PPO then starts from), and the critic to the discounted return the driven
   robots received (so that PPO's first advantages are not those of a random critic).

A robot's first step after a reset or a respawn is left out (the teacher's tracker has no
previous scan of it), as are the last steps of each round, whose returns are cut off.
Demonstration steps are not PPO steps: ``total_steps`` counts PPO's, and the run folder's
``warm_start.json`` (`WarmStart`) records what the warm start did. A resumed run continues
from its checkpoint and does not warm-start again.

All randomness is the env's (seeded by the run); the teacher and the deterministic policy
draw none, so a warm start is reproducible.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Protocol

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import VecEnv

from mapf_env.config import NavigationConfig
from mapf_env.heuristic import HeuristicController
from mapf_env.orca.sensed import SensorOrcaController
from sb3_ext.config import IMITATION_TEACHERS

BATCH_SIZE = 1024
"""Samples per gradient step of the fit (ours). The fit is most of a warm start's time, which
was 269 s of a 370 s run (1.5 M agent-steps of PPO after it; docs/training.md)."""

LEARNING_RATE = 1e-3
"""Adam's rate for the fit (ours: supervised regression takes a larger rate than PPO's)."""

MEAN_BOUND = 3.0
"""The largest pre-tanh mean the fit leaves unpunished (tanh 3 = 0.995). A teacher's full force
is exactly ±1, which tanh reaches only at infinity: unbounded, the fit drove means past 17,
where the log-probability of a sampled action is in the hundreds and PPO's ratio overflowed
to NaN within 0.6 M steps (measured)."""


class Teacher(Protocol):
    """What DAgger needs of a teacher: labels for a batch of observations, told what ran."""

    def reset(self) -> None:
        """Forget the previous step: every robot starts a new episode."""

    def label(self, observations: np.ndarray) -> np.ndarray:
        """(R, 2) actions for the robots' own (R, obs_dim) observations."""

    def executed(self, actions: np.ndarray) -> None:
        """The (R, 2) actions the env ran after the last `label` (a student's, in DAgger)."""


class _OrcaTeacher:
    def __init__(self, config: NavigationConfig) -> None:
        self.orca = SensorOrcaController(config)

    def reset(self) -> None:
        self.orca.reset()

    def label(self, observations: np.ndarray) -> np.ndarray:
        return self.orca.act_batch(observations)

    def executed(self, actions: np.ndarray) -> None:
        self.orca.tracker.applied(actions)  # its velocity estimate needs the applied force


class _HeuristicTeacher:
    def __init__(self, config: NavigationConfig) -> None:
        self.heuristic = HeuristicController(config)

    def reset(self) -> None:
        pass

    def label(self, observations: np.ndarray) -> np.ndarray:
        return self.heuristic.act_batch(observations)

    def executed(self, actions: np.ndarray) -> None:
        pass


def make_teacher(name: str, config: NavigationConfig) -> Teacher:
    """The teacher `name` (one of `sb3_ext.config.IMITATION_TEACHERS`) for robots of `config`."""
    if name == "orca-sensor":
        return _OrcaTeacher(config)
    if name == "heuristic":
        return _HeuristicTeacher(config)
    raise ValueError(f"imitation_teacher must be one of {list(IMITATION_TEACHERS)} or None, "
                     f"got {name!r}")


@dataclass
class Demonstrations:
    """Labelled samples: the rows PPO sees, the teacher's actions, the returns received."""

    observations: np.ndarray
    actions: np.ndarray
    returns: np.ndarray

    def __len__(self) -> int:
        return len(self.actions)

    @staticmethod
    def joined(parts: list[Demonstrations]) -> Demonstrations:
        """All samples of `parts`, in order."""
        return Demonstrations(*(np.concatenate([getattr(p, f) for p in parts])
                                for f in ("observations", "actions", "returns")))


@dataclass(frozen=True)
class WarmStart:
    """What a warm start did (the run folder's warm_start.json)."""

    teacher: str
    rounds: int
    samples: int
    """Labelled samples the last fit used (all rounds)."""
    action_error: list[float]
    """Per round, the fit's final mean squared error of the actions."""
    value_error: list[float]
    """Per round, the fit's final mean squared error of the values."""
    seconds: float

    def to_dict(self) -> dict[str, object]:
        """Plain JSON data."""
        return asdict(self)


def discounted_returns(rewards: np.ndarray, dones: np.ndarray, gamma: float) -> np.ndarray:
    """(T, E) returns ``G_t = r_t + gamma (1 - done_t) G_{t+1}``, 0 after the last step."""
    returns = np.zeros_like(rewards, dtype=np.float64)
    following = np.zeros(rewards.shape[1])
    for t in range(len(rewards) - 1, -1, -1):  # T steps of whole-batch arithmetic
        following = rewards[t] + gamma * (1.0 - dones[t]) * following
        returns[t] = following
    return returns.astype(np.float32)


def return_horizon(gamma: float, steps: int) -> int:
    """The last steps of a round whose cut-off returns are dropped.

    3 / (1 - gamma) steps, at most half the round: rewards beyond them weigh less than
    gamma**(3 / (1 - gamma)) < e**-3.
    """
    horizon = steps if gamma >= 1.0 else math.ceil(3.0 / (1.0 - gamma) - 1e-9)  # 30, not 31
    return min(horizon, steps // 2)


def collect(env: VecEnv, model: PPO, teacher: Teacher, local: slice, steps: int,
            student_drives: bool, gamma: float) -> Demonstrations:
    """`steps` vec-env steps of `env`, every robot's observation labelled by the teacher.

    The teacher drives, or with `student_drives` `model`'s deterministic policy does (DAgger);
    see the module docstring for the samples left out.
    """
    observations = env.reset()
    teacher.reset()
    fresh = np.ones(len(observations), bool)
    rows, labels, keep, rewards, dones = [], [], [], [], []
    for _ in range(steps):
        label = teacher.label(observations[:, local])
        if student_drives:
            actions, _ = model.predict(observations, deterministic=True)
            teacher.executed(actions)
        else:
            actions = label
        rows.append(observations)
        labels.append(label)
        keep.append(~fresh)
        observations, reward, done, _ = env.step(actions)
        rewards.append(reward)
        dones.append(done.astype(np.float32))
        fresh = done.astype(bool)
    returns = discounted_returns(np.stack(rewards), np.stack(dones), gamma)
    usable = np.stack(keep)
    usable[len(usable) - return_horizon(gamma, steps):] = False
    return Demonstrations(np.stack(rows)[usable].astype(np.float32),
                          np.stack(labels)[usable].astype(np.float32), returns[usable])


def _latents(policy: ActorCriticPolicy, observations: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """The actor's and the critic's latents, as SB3's ``ActorCriticPolicy.forward`` gets them.

    One features pass when the extractor is shared (as in training), one each otherwise.
    """
    features = policy.extract_features(observations)
    if policy.share_features_extractor:
        return policy.mlp_extractor(features)
    pi_features, vf_features = features
    return (policy.mlp_extractor.forward_actor(pi_features),
            policy.mlp_extractor.forward_critic(vf_features))


def fit(model: PPO, demonstrations: Demonstrations, epochs: int, log_std: float,
        seed: int) -> tuple[float, float]:
    """Fit actor, log-std head and critic to `demonstrations` (module docstring, step 3).

    Returns the last epoch's mean squared errors of the actions and of the values.
    """
    policy = model.policy
    policy.set_training_mode(True)
    optimizer = th.optim.Adam(policy.parameters(), lr=LEARNING_RATE)
    device = policy.device
    observations = th.as_tensor(demonstrations.observations, device=device)
    actions = th.as_tensor(demonstrations.actions, device=device)
    returns = th.as_tensor(demonstrations.returns, device=device)
    generator = th.Generator().manual_seed(seed)
    count = len(demonstrations)
    action_error = value_error = 0.0
    for _ in range(epochs):
        order = th.randperm(count, generator=generator).to(device)
        action_sum = value_sum = 0.0
        for start in range(0, count, BATCH_SIZE):
            batch = order[start:start + BATCH_SIZE]
            latent_pi, latent_vf = _latents(policy, observations[batch])
            mean = policy.action_net(latent_pi)
            action_loss = ((th.tanh(mean) - actions[batch]) ** 2).mean()
            saturation = ((mean.abs() - MEAN_BOUND).clamp(min=0.0) ** 2).mean()
            std_loss = ((policy.log_std_net(latent_pi) - log_std) ** 2).mean()
            value_loss = ((policy.value_net(latent_vf).squeeze(-1) - returns[batch]) ** 2).mean()
            optimizer.zero_grad()
            (action_loss + saturation + 0.01 * std_loss + 0.01 * value_loss).backward()
            optimizer.step()
            action_sum += action_loss.item() * len(batch)
            value_sum += value_loss.item() * len(batch)
        action_error, value_error = action_sum / count, value_sum / count
    policy.set_training_mode(False)
    return action_error, value_error


def warm_start(model: PPO, env: VecEnv, local: slice, config: NavigationConfig, *,
               teacher: str, steps: int, rounds: int, epochs: int, log_std: float,
               seed: int) -> WarmStart:
    """DAgger from `teacher` into `model`'s policy on `env` (module docstring).

    Args:
        model: the fresh PPO model (its policy is trained in place).
        env: the env PPO trains on (all wrappers), one sub-env per robot.
        local: the columns of a row that are the robot's own observation (the teacher's input).
        config: the robots' environment (the teacher's physics and LIDAR).
        teacher: one of `sb3_ext.config.IMITATION_TEACHERS`.
        steps: vec-env steps per round.
        rounds: 1 = behaviour cloning only; more = DAgger rounds driven by the policy.
        epochs: passes over all samples after each round.
        log_std: the log-std the policy's std head is fitted to.
        seed: the fit's minibatch order.
    """
    began = time.perf_counter()
    tutor = make_teacher(teacher, config)
    gamma = float(model.gamma)
    parts: list[Demonstrations] = []
    action_errors: list[float] = []
    value_errors: list[float] = []
    for round_index in range(rounds):
        parts.append(collect(env, model, tutor, local, steps, round_index > 0, gamma))
        action_error, value_error = fit(model, Demonstrations.joined(parts), epochs, log_std,
                                        seed + round_index)
        action_errors.append(action_error)
        value_errors.append(value_error)
    return WarmStart(teacher, rounds, sum(len(p) for p in parts), action_errors, value_errors,
                     time.perf_counter() - began)
