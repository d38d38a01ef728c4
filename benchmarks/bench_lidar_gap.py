"""What a robot loses by seeing only its LIDAR: ORCA, its privileged inputs taken away one by one.

    python benchmarks/bench_lidar_gap.py [--agents 20 60 100] [--episodes 64]

The privileged ORCA (`mapf_env.orca.OrcaController`) reads every neighbour's true position and
velocity within 0.4; the sensor-only ORCA (`mapf_env.orca.sensed`) reads 12 LIDAR distances of
this step and the last. Between them, on the same held-out episodes of ``open``:

1. privileged, its own parameters (`mapf_env.orca.config.PRIVILEGED_ORCA`);
2. privileged, neighbours only within the LIDAR's range (0.1): what the range costs;
3. as 2 with the sensor-only parameters (`SENSOR_ORCA`: τ 1 s, margin 0.05, full
   responsibility): what the caution that noisy estimates need costs;
4. sensor-only: what estimating neighbours from 12 rays costs (no identities, a surface
   point per ray, velocities from one scan's change).

Printed per N: collision-free agent success, agent success, safe rate and contact steps per
robot. A learned policy that reads the LIDAR is bounded by what 4 can know, not by 1.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from mapf_env.config import NavigationConfig
from mapf_env.orca.config import PRIVILEGED_ORCA, SENSOR_ORCA
from mapf_experiment.reference_controllers import OrcaBatchController, SensorOrcaBatchController
from mapf_experiment.sweep import evaluate_sweep

COLUMNS = {"cf. agent success": "agent_success_collision_free",
           "agent success": "agent_success", "safe rate": "safe_rate",
           "contact steps/robot": "collisions_per_agent"}


def controllers() -> dict[str, object]:
    """The four rungs of the module docstring, by name."""
    lidar_range = NavigationConfig().lidar_range
    near = dataclasses.replace(PRIVILEGED_ORCA, neighbor_distance=lidar_range)
    cautious = dataclasses.replace(SENSOR_ORCA, neighbor_distance=lidar_range)
    return {
        "privileged": OrcaBatchController("orca (privileged)"),
        "privileged, LIDAR range": OrcaBatchController("orca (privileged, LIDAR range)", near),
        "privileged, LIDAR range, sensor parameters": OrcaBatchController(
            "orca (privileged, LIDAR range, sensor parameters)", cautious),
        "sensor-only": SensorOrcaBatchController("orca (sensor-only)"),
    }


def main() -> None:
    """Play each rung on the same held-out episodes and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[20, 60, 100])
    parser.add_argument("--episodes", type=int, default=64)
    args = parser.parse_args()
    print(f"open, {args.episodes} held-out episodes per N")
    print("controller | N | " + " | ".join(COLUMNS))
    for name, controller in controllers().items():
        for n in args.agents:
            rows = evaluate_sweep(controller, (n,), args.episodes)
            cells = " | ".join(f"{np.mean([row[key] for row in rows]):.3f}"
                               for key in COLUMNS.values())
            print(f"{name} | {n} | {cells}", flush=True)


if __name__ == "__main__":
    main()
