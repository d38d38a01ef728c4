"""Train IPPO (local observations only) with `sb3_ext.train` and evaluate it briefly.

    python examples/train_ippo.py --agents 4 --steps 50000 --out runs/ippo

Running it again continues the run in --out. Evaluation plays held-out seeds with
deterministic actions (tanh of the mean), as in the thesis' tests.
"""

import argparse

import numpy as np
from stable_baselines3 import PPO

import mapf_env
from mapf_env.rollout import run_episode
from sb3_ext.config import PPOConfig
from sb3_ext.train import train

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--agents", type=int, default=4)
parser.add_argument("--steps", type=int, default=50_000)
parser.add_argument("--out", default="runs/ippo")
args = parser.parse_args()

config = PPOConfig(algo="ippo", n_agents=args.agents, total_steps=args.steps,
                   learning_rate=1e-3)  # a faster rate than the default suits small budgets
model = PPO.load(train(config, args.out), device="cpu")  # SB3's zip: trusted files only
env = mapf_env.parallel_env(n_agents=args.agents)
metrics = [run_episode(env, lambda obs: model.predict(obs, deterministic=True)[0], 10_000 + s)
           for s in range(8)]
print("agent success on 8 held-out seeds:", np.mean([m["agent_success"] for m in metrics]))
