"""How a robot's force becomes its velocity over one env step, as ORCA's tracking layer needs.

ORCA chooses velocities and assumes they take effect at once; our robots are force-driven
discs with mass and drag. Between contacts one env step of ``substeps`` pymunk substeps of
length h maps the velocity v and the constant force F linearly (pymunk first updates the
body with its velocity, then updates the velocity with damping d per substep,
``v <- d v + F h / m``)::

    v' = a v + b F                (end-of-step velocity)
    x' - x = c v + e F            (displacement)

with ``a = d^S``, ``b = (h / m) Σ_{k<S} d^k``, ``c = h Σ_{k<S} d^k`` and
``e = (h² / m) Σ_{k<S} Σ_{j<k} d^j`` (the force already multiplied by
``force_multiplier``). At the defaults (dt 0.1, 4 substeps, drag 0.25, mass 1):
``v' = 0.5625 v + 0.0816 F``, so full force along an axis gives a terminal speed of 0.1866.

`VelocityModel` turns this into the three things ORCA needs: the box of velocities reachable
in one step (the hard rows of `mapf_env.orca.program`, since each force component lies in
[-1, 1]), the force that reaches a chosen velocity, and a robot's own velocity recovered from
its displacement and the force it applied (what a robot knows without a velocity sensor).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapf_env.config import NavigationConfig
from mapf_env.world import DRAG_INTERVAL


@dataclass(frozen=True)
class VelocityModel:
    """The linear one-step dynamics ``v' = a v + b u``, ``dx = c v + e u`` (u: the action)."""

    a: float
    b: float
    c: float
    e: float
    dt: float

    @classmethod
    def of(cls, config: NavigationConfig) -> VelocityModel:
        """The model of `config`'s physics (mass, drag, dt, substeps, force multiplier)."""
        h = config.substep_dt
        d = (1.0 - config.drag) ** (h / DRAG_INTERVAL)
        gain = config.force_multiplier * h / config.agent_mass  # velocity per substep, u = 1
        powers = d ** np.arange(config.substeps + 1)  # d^0 .. d^S
        partial = np.cumsum(powers[:-1])  # Σ_{j<k} d^j for k = 1..S
        return cls(a=float(powers[-1]), b=float(gain * partial[-1]),
                   c=float(h * powers[:-1].sum()), e=float(h * gain * partial[:-1].sum()),
                   dt=float(config.dt))

    @property
    def terminal_speed(self) -> float:
        """Speed along an axis under a full action component (1) held forever."""
        return self.b / (1.0 - self.a)

    def reachable_box(self, velocities: np.ndarray) -> np.ndarray:
        """(N, 4, 3) hard rows ``n · v' <= b``: the velocities reachable in one step.

        Rows +x, -x, +y, -y of the box ``a v + b [-1, 1]^2``.
        """
        centre = self.a * np.asarray(velocities, np.float64)
        rows = np.empty((len(centre), 4, 3))
        rows[:, :, :2] = [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)]
        rows[:, 0, 2] = centre[:, 0] + self.b
        rows[:, 1, 2] = self.b - centre[:, 0]
        rows[:, 2, 2] = centre[:, 1] + self.b
        rows[:, 3, 2] = self.b - centre[:, 1]
        return rows

    def actions_for(self, targets: np.ndarray, velocities: np.ndarray) -> np.ndarray:
        """(N, 2) float32 actions in [-1, 1] that take `velocities` to `targets` in one step."""
        actions = (np.asarray(targets, np.float64) - self.a * np.asarray(velocities)) / self.b
        return np.clip(actions, -1.0, 1.0).astype(np.float32)

    def predicted(self, velocities: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(N, 2) end-of-step velocities after `actions` (contacts aside)."""
        actions = np.clip(np.asarray(actions, np.float64), -1.0, 1.0)
        return self.a * np.asarray(velocities, np.float64) + self.b * actions

    def velocity_from_displacement(self, displacement: np.ndarray, actions: np.ndarray
                                   ) -> np.ndarray:
        """(N, 2) end-of-step velocities from a step's displacement and its clipped actions.

        Exact between contacts: the step's start velocity is ``(dx - e u) / c``. A contact
        or the containment backstop makes one step's estimate wrong, never the next ones.
        """
        actions = np.clip(np.asarray(actions, np.float64), -1.0, 1.0)
        start = (np.asarray(displacement, np.float64) - self.e * actions) / self.c
        return self.a * start + self.b * actions
