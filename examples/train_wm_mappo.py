"""Train WM-MAPPO: actor and critic read local obs + h, the frozen encoder's map summary.

    python examples/train_wm_mappo.py --encoder encoder.pt --agents 4 --steps 30000

``--encoder`` is a file written by ``wm_encoder`` (``wm-encoder export``); h is computed once
per env step for the whole scene. Without it, the weight-free baseline
`sb3_ext.representations.DownsampledMap` (4×4 average-pooled map, 48 numbers) stands in,
trained with SB3 directly (`NormalizingPPO` is SB3's PPO with the options of
`PPOConfig`) to show how any `MapEncoderLike` plugs in.
"""

import argparse

from sb3_ext.builder import ppo_kwargs
from sb3_ext.callbacks import MapfMetricsCallback
from sb3_ext.config import PPOConfig
from sb3_ext.normalizing_ppo import NormalizingPPO
from sb3_ext.policies import ThesisPolicy
from sb3_ext.representations import DownsampledMap
from sb3_ext.training import train
from sb3_ext.vec_env import make_mapf_vec_env

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--encoder", default=None, help="frozen-encoder file")
parser.add_argument("--agents", type=int, default=4)
parser.add_argument("--steps", type=int, default=30_000)
parser.add_argument("--out", default="runs/wm-mappo")
args = parser.parse_args()

if args.encoder:  # the full pipeline: run folder, config.json, checkpoints, resume
    config = PPOConfig(algo="wm-mappo", n_agents=args.agents, total_steps=args.steps,
                       encoder_path=args.encoder, learning_rate=1e-3)
    print("model saved to", train(config, args.out))
else:
    print("no --encoder given: h = DownsampledMap (4x4 pooled global map, no learning)")
    config = PPOConfig(n_agents=args.agents, learning_rate=1e-3)  # Table 5.1 values
    venv = make_mapf_vec_env("wm-mappo", args.agents, config.n_envs, encoder=DownsampledMap())
    model = NormalizingPPO(ThesisPolicy, venv, **ppo_kwargs(config), seed=0, device="cpu",
                           policy_kwargs={"obs_dim": venv.obs_dim,
                                          "context_dim": venv.context_dim})
    model.learn(args.steps, callback=MapfMetricsCallback())
    model.save("wm_mappo_downsampled.zip")
    print("model saved to wm_mappo_downsampled.zip")
