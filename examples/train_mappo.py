"""Train MAPPO with plain SB3: `make_mapf_vec_env` + `ThesisPolicy` are all it takes.

    python examples/train_mappo.py --agents 4 --steps 30000

Each agent's observation is ``[local (14) | all agents' local obs, own first (N·14)]``; the
actor reads the first slice, the centralized critic the second (``venv.slices``), so the
trained actor runs with any number of agents. `sb3_ext.training.train` does the same with
checkpoints, resuming and the mapf/* TensorBoard scalars.
"""

import argparse

from stable_baselines3 import PPO

from sb3_ext.callbacks import MapfMetricsCallback
from sb3_ext.config import PPOConfig
from sb3_ext.policies import ThesisPolicy
from sb3_ext.vec_env import make_mapf_vec_env

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--agents", type=int, default=4)
parser.add_argument("--steps", type=int, default=30_000)
args = parser.parse_args()

c = PPOConfig(algo="mappo", n_agents=args.agents)  # thesis Table 5.1 values
venv = make_mapf_vec_env("mappo", args.agents, c.n_envs, seed=0)
model = PPO(ThesisPolicy, venv, n_steps=c.n_steps, batch_size=c.batch_size,
            n_epochs=c.n_epochs, gamma=c.gamma, gae_lambda=c.gae_lambda,
            clip_range=c.clip_range, clip_range_vf=c.clip_range_vf, ent_coef=c.ent_coef,
            learning_rate=1e-3, seed=0, device="cpu", verbose=1,
            policy_kwargs={"obs_dim": venv.obs_dim, "critic_slice": venv.slices["critic"]})
model.learn(args.steps, callback=MapfMetricsCallback())  # prints mapf/* with SB3's table
model.save("mappo_example.zip")
