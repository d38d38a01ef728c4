"""Train IPPO (local observations only) with `sb3_ext.training` and evaluate it briefly.

    python examples/train_ippo.py --agents 4 --steps 50000 --out runs/ippo

Running it again continues the run in --out. Evaluation loads the actor with
`sb3_ext.load_actor` (no unpickling) and plays the first 8 episodes of ``mapf-eval``'s held-out
seeds with deterministic actions (tanh of the mean), as in the thesis' tests.
"""

import argparse

import numpy as np

import mapf_env
from mapf_env.rollout import run_episode
from mapf_experiment.sweep import EVAL_SEED, episode_seed
from sb3_ext import PPOConfig, load_actor, train

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--agents", type=int, default=4)
parser.add_argument("--steps", type=int, default=50_000)
parser.add_argument("--out", default="runs/ippo")
args = parser.parse_args()

config = PPOConfig(algo="ippo", n_agents=args.agents, total_steps=args.steps,
                   learning_rate=1e-3)  # a faster rate than the default suits small budgets
train(config, args.out)
actor = load_actor(args.out).actor  # the weights only, never unpickled (unlike PPO.load)
env = mapf_env.parallel_env(n_agents=args.agents)
# the evaluation seeds of mapf-eval: disjoint from every training seed
metrics = [run_episode(env, actor, episode_seed(EVAL_SEED, args.agents, episode))
           for episode in range(8)]
print("agent success on 8 held-out episodes:", np.mean([m["agent_success"] for m in metrics]))
