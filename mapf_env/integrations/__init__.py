"""Routes into other RL libraries, each a module of its own: `rllib` (Ray RLlib), `torchrl`.

Importing this package imports neither, and ``import mapf_env`` imports neither this package:
each module needs its library (the ``distributed`` extra) only when it is imported itself.
"""
