"""ORCA (optimal reciprocal collision avoidance) for force-driven robots, and what it is made of.

- `OrcaController` (`mapf_env.orca.privileged`): ORCA on the true state of every robot, the
  *privileged* reference (ceiling of a reactive controller);
- `SensorOrcaController` (`mapf_env.orca.sensed`): ORCA on what a policy observes (its goal
  vector and LIDAR, this step and the last), the fair classical peer of a learned policy;
- `OrcaConfig` (`mapf_env.orca.config`): the parameters, validated, tuned on training seeds;
- the parts: `dynamics` (force <-> velocity over one step), `half_planes` (ORCA's constraints),
  `program` (the 2-D program and its infeasible fallback), `solver` (one step for N robots).

The safety filter that wraps any controller is `mapf_env.safety_filter`.
"""

from mapf_env.orca.config import OrcaConfig
from mapf_env.orca.privileged import OrcaController

__all__ = ["OrcaConfig", "OrcaController"]
