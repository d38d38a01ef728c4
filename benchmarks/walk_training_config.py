"""The walk of a training config from `sb3_ext.training.train` to the PPO constructor.

    python benchmarks/walk_training_config.py [--algo ippo] [--list]

It runs one tiny `train` call (2 robots, 1 scene, 8 steps) under `sys.setprofile` and records
every function of our packages entered between ``train`` and the moment the PPO object's
``__init__`` starts (the constructor's own code, SB3's, is not part of the walk). Calls into
other libraries are transparent, but our functions they call back (a wrapper's ``reset``)
count; comprehensions, generator expressions and lambdas are not functions one reads and do
not count. It prints:

- calls: the functions of our code entered along the path;
- stays: those calls taken in order, consecutive calls in the same module merged: each stay
  is one visit to a module, from entering it until the walk moves to another;
- rooms: the distinct modules visited;
- returns: stays in a room visited before (stays - rooms): how often the reader comes back
  to a module already read;
- check_algo: how often the algorithm name is checked on the way.

``--list`` prints the calls in order (indented by depth) and, per module, its stays. The
counts do not depend on timing: the same code gives the same numbers.
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
from pathlib import Path
from typing import Any

OURS = ("mapf_env", "mapf_common", "wm_encoder", "sb3_ext", "mapf_experiment")
SKIPPED = ("<listcomp>", "<dictcomp>", "<setcomp>", "<genexpr>", "<lambda>", "<module>")


def walk(algo: str = "ippo") -> list[tuple[int, str, str]]:
    """(depth below ``train``, module, function) of every stay, in the order entered."""
    from sb3_ext.config import PPOConfig
    from sb3_ext.training import train

    config = PPOConfig(algo=algo, n_agents=2, n_envs=1, n_steps=8, total_steps=16,
                       checkpoint_every=0, n_minibatches=2)
    stays: list[tuple[int, str, str]] = []
    state: dict[str, Any] = {"on": False, "done": False, "depth": 0}

    def profile(frame: Any, event: str, arg: Any) -> None:
        if state["done"]:
            return
        module = frame.f_globals.get("__name__", "")
        if event == "call":
            name = frame.f_code.co_name
            if not state["on"]:
                if module == "sb3_ext.training" and name == "train":
                    state["on"] = True
                else:
                    return
            if name == "__init__" and _is_ppo(frame):
                state["done"] = True
                return
            state["depth"] += 1
            if module.split(".")[0] in OURS and name not in SKIPPED:
                stays.append((state["depth"], module, frame.f_code.co_qualname))
        elif event == "return" and state["on"]:
            state["depth"] -= 1

    with tempfile.TemporaryDirectory() as tmp:
        sys.setprofile(profile)
        try:
            train(config, Path(tmp) / "run", progress_bar=False)
        finally:
            sys.setprofile(None)
    return stays


def _is_ppo(frame: Any) -> bool:
    """Whether `frame` is the ``__init__`` of a PPO class (SB3's or a subclass of ours)."""
    self = frame.f_locals.get("self")
    return self is not None and any(cls.__name__ == "PPO" and
                                    cls.__module__.startswith("stable_baselines3")
                                    for cls in type(self).__mro__)


def main(argv: list[str] | None = None) -> None:
    """Print the stays, rooms and returns of the walk (and the stays with ``--list``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="ippo")
    parser.add_argument("--list", action="store_true", help="print every stay")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    calls = walk(args.algo)
    stays = [module for k, (_, module, _) in enumerate(calls)
             if k == 0 or calls[k - 1][1] != module]
    visits = collections.Counter(stays)
    if args.list:
        for depth, module, name in calls:
            print(f"{'  ' * (depth - 1)}{module}.{name}")
        print()
        for module, count in visits.most_common():
            print(f"{count:5d}  {module}")
        print()
    rooms = len(visits)
    checks = sum(1 for _, _, name in calls if name == "check_algo")
    print(f"algo {args.algo}: {len(calls)} calls, {len(stays)} stays, {rooms} rooms, "
          f"{len(stays) - rooms} returns, check_algo {checks}x")


if __name__ == "__main__":
    main()
