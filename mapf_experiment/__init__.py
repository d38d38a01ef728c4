"""mapf_experiment: evaluation sweeps and the thesis experiment (Figures 5.3 and 5.4).

It sits on top of the three other packages: `mapf_env` (the scenes), `wm_encoder` (the world
model) and `sb3_ext` (the trained agents). Evaluation of the heuristic controller and of random
actions needs only `mapf_env`; trained models need the ``rl`` extra.
"""
