"""Environment throughput: agent-steps/s through the PettingZoo API, state() every step.

    python benchmarks/bench_env.py [--steps 2000] [--agents 20 100 1000] [--containment-cost]

One process, random actions (pre-drawn arrays turned into the action dict each step, as a
policy's output would be), ``state()`` rendered every step, episodes reset when they end (the
reset cost is included). The world is scaled with N so that density stays that of 20 robots in
[-1, 1]^2: half_size = sqrt(N / 20). A second, instrumented pass splits the step cost into
physics, LIDAR (with the neighbour search), map drawing, and the rest (rewards, observations,
metrics, dict building); the split slows the run slightly, so the headline figure comes from
the uninstrumented pass.

``--containment-cost`` instead times the env with and without the containment guarantee of
`mapf_env.world` (the backstop after every step and the walls' backing boxes), in interleaved
rounds in the same process, so that the machine's load affects both alike.
"""

from __future__ import annotations

import argparse
import math
import time
from collections import defaultdict

import numpy as np

import mapf_env
import mapf_env.navigation as env_module
from mapf_env.global_map import GlobalMapRenderer
from mapf_env.world import PhysicsWorld


def _make(n_agents: int) -> mapf_env.NavigationEnv:
    return mapf_env.parallel_env(n_agents=n_agents, half_size=math.sqrt(n_agents / 20),
                                 max_cycles=128)


def run(env: mapf_env.NavigationEnv, steps: int, seed: int = 0) -> float:
    """Seconds for `steps` environment steps (with resets and state() every step)."""
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(64, env.config.n_agents, 2)).astype(np.float32)
    agents = env.possible_agents
    env.reset(seed=seed)
    start = time.perf_counter()
    episode = 0
    for t in range(steps):
        actions_t = dict(zip(agents, actions[t % 64], strict=True))
        _, _, terminations, truncations, _ = env.step(actions_t)
        env.state()
        if terminations[agents[0]] or truncations[agents[0]]:
            episode += 1
            env.reset(seed=seed + episode)
    return time.perf_counter() - start


class _Split:
    """Wraps the hot functions with timers for the instrumented pass."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    def wrap(self, owner, name: str, label: str) -> None:
        original = getattr(owner, name)
        seconds = self.seconds

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                seconds[label] += time.perf_counter() - start

        setattr(owner, name, timed)
        self._restore.append((owner, name, original))

    def __enter__(self) -> _Split:
        self._restore: list = []
        self.wrap(PhysicsWorld, "step", "physics")
        self.wrap(env_module, "cast_lidar", "lidar")
        self.wrap(env_module, "self_pairs", "lidar")  # the neighbour search feeds the LIDAR
        self.wrap(GlobalMapRenderer, "draw", "map drawing")
        return self

    def __exit__(self, *exc) -> None:
        for owner, name, original in reversed(self._restore):
            setattr(owner, name, original)


class _WithoutContainment:
    """Turns off the backstop and the walls' backing boxes (for `--containment-cost` only)."""

    def __enter__(self) -> _WithoutContainment:
        self._saved = PhysicsWorld._keep_clear, PhysicsWorld._backing_boxes
        PhysicsWorld._keep_clear = lambda self, previous: None
        PhysicsWorld._backing_boxes = lambda self: []
        return self

    def __exit__(self, *exc) -> None:
        PhysicsWorld._keep_clear, PhysicsWorld._backing_boxes = self._saved


def containment_cost(agents: list[int], steps: int, rounds: int = 7) -> None:
    """Print the env's speed with and without containment (best of `rounds` each) and its cost.

    Rounds alternate which variant goes first; the cost is the median over rounds of the
    paired time ratio, which a machine whose speed drifts between rounds disturbs less than a
    ratio of bests. (Timing `PhysicsWorld._keep_clear` alone would mislead: as the first to
    read the positions pymunk has just written, it takes over a cache-miss cost that the
    neighbour search paid before.)
    """
    print("| N | agent-steps/s with containment | without | cost (median of paired rounds) |")
    print("|---|---|---|---|")
    for n in agents:
        n_steps = max(50, steps * 20 // n) if n > 100 else steps
        env = _make(n)
        run(env, min(n_steps, 100))  # warm-up
        times: dict[str, list[float]] = {"with": [], "without": []}
        for round_index in range(rounds):
            for variant in (("with", "without") if round_index % 2 == 0
                            else ("without", "with")):
                if variant == "with":
                    times["with"].append(run(env, n_steps))
                else:
                    with _WithoutContainment():
                        times["without"].append(run(env, n_steps))
        ratios = sorted(w / wo for w, wo in zip(times["with"], times["without"], strict=True))
        print(f"| {n} | {n_steps * n / min(times['with']):,.0f} | "
              f"{n_steps * n / min(times['without']):,.0f} | "
              f"{ratios[len(ratios) // 2] - 1.0:+.1%} |")


def main() -> None:
    """Print agent-steps/s and where a step's time goes at each N (or the containment cost)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--agents", type=int, nargs="+", default=[20, 100, 1000])
    parser.add_argument("--containment-cost", action="store_true",
                        help="time the env with and without the containment guarantee")
    args = parser.parse_args()
    if args.containment_cost:
        containment_cost(args.agents, args.steps)
        return
    rows = []
    for n in args.agents:
        steps = max(50, args.steps * 20 // n) if n > 100 else args.steps
        env = _make(n)
        run(env, min(steps, 100))  # warm-up
        total = min(run(env, steps) for _ in range(3))
        with _Split() as split:
            instrumented = run(env, steps)
        parts = dict(split.seconds)
        parts["rest (rewards, obs, dicts)"] = instrumented - sum(parts.values())
        rows.append((n, steps, total, {k: v / instrumented for k, v in parts.items()}))
    base_cost = None
    print("| N | agent-steps/s | us per step | us per agent-step | vs N=20 | "
          "physics | LIDAR | map | rest |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n, steps, total, split in rows:
        per_agent = total / (steps * n)
        base_cost = per_agent if base_cost is None and n == 20 else base_cost
        ratio = f"{per_agent / base_cost:.2f}x" if base_cost else "-"
        print(f"| {n} | {steps * n / total:,.0f} | {total / steps * 1e6:,.0f} | "
              f"{per_agent * 1e6:.2f} | {ratio} | {split['physics']:.0%} | "
              f"{split['lidar']:.0%} | {split['map drawing']:.0%} | "
              f"{split['rest (rewards, obs, dicts)']:.0%} |")


if __name__ == "__main__":
    main()
