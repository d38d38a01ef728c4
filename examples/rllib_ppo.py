"""Parameter-shared PPO on mapf_env with RLlib, reporting the mapf episode metrics.

    python examples/rllib_ppo.py --agents 4 --iterations 60

One RLModule ("shared") drives every robot of ``ParallelPettingZooEnv(mapf_env.parallel_env())``
(RLlib's new API stack, RLlib 2.61). RLlib by itself reports only returns and lengths;
`MapfMetricsCallback` adds the team metrics of `mapf_env.metrics` (`METRICS` and
`DIAGNOSTIC_METRICS`) to every result as ``result["env_runners"]["mapf/<name>"]``: the mean
over the episodes that ended in the iteration (at most the last
``metrics_num_episodes_for_smoothing``, 100), as RLlib's own ``episode_return_mean``. Each
iteration prints the env steps so far, the training time, and agent success, episode success
and collisions per agent of its training episodes (stochastic actions).

What to expect with the defaults (4 agents, 128-step episodes, 2048 env steps = 8192
agent-steps per iteration, sampling in the driver: ``--num-env-runners 0``), measured on 2
busy CPU cores: 5-8 s per iteration plus about 10 s for Ray to start. Agent success stays
near 0.1 for 15-25 iterations, then climbs within a few. Of three runs, two passed 0.9 at
iteration 25 (2.6 min of training) and 27 (2.5 min) and reached agent and episode success
1.00 by iteration 30-32; the third was still at 0.2-0.3 when it stopped after 30 iterations
(4.1 min). Runs with the same ``--seed`` differ (two of these were seed 1), hence the
default of 60 iterations (about 6 min).

The callback and the config live in `mapf_env.integrations.rllib` (installed with the
package); this script is their command line.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import ray

from mapf_env.integrations.rllib import iteration_line, ppo_config, register


def main(argv: Sequence[str] | None = None) -> None:
    """Train for ``--iterations`` iterations, printing one line per iteration."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-cycles", type=int, default=128)
    parser.add_argument("--num-env-runners", type=int, default=0,
                        help="0: sample in the driver process (fastest on few cores)")
    args = parser.parse_args(argv)

    ray.init(num_cpus=args.num_env_runners + 1, include_dashboard=False)
    try:
        register()
        algo = ppo_config(n_agents=args.agents, max_cycles=args.max_cycles, seed=args.seed,
                          num_env_runners=args.num_env_runners).build_algo()
        start = time.perf_counter()
        for _ in range(args.iterations):
            print(iteration_line(algo.train()), flush=True)
        print(f"{args.iterations} iterations in {(time.perf_counter() - start) / 60:.1f} min")
        algo.stop()
    finally:
        ray.shutdown()


if __name__ == "__main__":
    main()
