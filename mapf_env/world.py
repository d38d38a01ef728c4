"""The rigid-body simulation: a pymunk Space with walls, static obstacles and disc robots.

The world is rebuilt from scratch on every reset, because pymunk caches contact impulses
between steps (warm starting): reusing a Space would make an episode depend on the previous
one. Forces go in and positions/velocities come out as (N, 2) numpy arrays through
`pymunk.batch`, so there is no per-robot Python work in a step.

Physics choices (VMAS references, see `NavigationConfig`):

- robots are bodies of mass `agent_mass` with infinite moment (they never rotate), a circle
  shape of `agent_radius`, no friction;
- drag is pymunk's global `Space.damping`, chosen so that every 0.05 s (one VMAS substep)
  keeps `1 - drag` of the velocity, whatever our number of substeps;
- pymunk multiplies the elasticities of the two shapes in a contact, so every shape gets
  `sqrt(elasticity)` and every contact (robot–robot, robot–wall, robot–obstacle) has
  restitution `elasticity`;
- walls are thick static boxes outside the square, so that fast robots cannot tunnel through;
- pymunk's default collision slop (0.1 world units) is far larger than a robot, so it is set
  to a small fraction of the radius.
"""

from __future__ import annotations

import math
import weakref

import numpy as np
import pymunk
import pymunk.batch as batch

from mapf_env.config import NavigationConfig

DRAG_INTERVAL = 0.05
"""Seconds over which `drag` is the lost fraction of velocity (VMAS's substep: 0.1 s / 2)."""

_STATE_FIELDS = batch.BodyFields.POSITION | batch.BodyFields.VELOCITY
_FORCE_FIELDS = batch.BodyFields.FORCE


class NativeBuffer(batch.Buffer):
    """A `pymunk.batch.Buffer` that frees its native arrays when it is garbage-collected.

    pymunk 7.4's Buffer allocates two C arrays (``pmFloatArrayNew`` / ``pmIntArrayNew``, the
    float records and the body ids) and never frees them, nor the internal storage that
    ``set_float_buf`` / ``set_int_buf`` replace with external memory. A world allocates three
    buffers, so every ``reset()`` leaked about 0.5 KB plus 12 bytes per robot per record
    field ever read (measured: 537 B per reset at 2 robots, 3.1 KB per reset-and-step at 50).
    This subclass registers a finalizer that frees both arrays with pymunk's own
    ``pmFloatArrayFree`` / ``pmIntArrayFree``; where a buffer was bound to external memory
    (numpy), the finalizer first puts back the native storage it replaced, so that only memory
    allocated by pymunk is ever freed. Relies on the private ``_float_arr`` / ``_int_arr`` /
    ``_float_buf`` / ``_int_buf`` attributes of pymunk 7.x (pinned ``<8`` in pyproject.toml).
    """

    def __init__(self) -> None:
        super().__init__()
        # The native storage replaced by set_*_buf, to free instead of the external memory.
        self._replaced: list = [None, None]
        weakref.finalize(self, _free_native_arrays, self._float_arr, self._int_arr,
                         self._replaced)

    def set_float_buf(self, buffer: np.ndarray) -> None:
        """Bind the float records to `buffer` (kept alive by this object), see pymunk."""
        if self._float_buf is None:
            self._replaced[0] = self._float_arr.arr
        super().set_float_buf(buffer)

    def set_int_buf(self, buffer: np.ndarray) -> None:
        """Bind the integer records to `buffer` (kept alive by this object), see pymunk."""
        if self._int_buf is None:
            self._replaced[1] = self._int_arr.arr
        super().set_int_buf(buffer)


def _free_native_arrays(float_arr, int_arr, replaced: list) -> None:
    """Finalizer of `NativeBuffer`: free its arrays, never the external memory it was given."""
    if replaced[0] is not None:
        float_arr.arr = replaced[0]
    if replaced[1] is not None:
        int_arr.arr = replaced[1]
    batch.lib.pmFloatArrayFree(float_arr)
    batch.lib.pmIntArrayFree(int_arr)


class PhysicsWorld:
    """One episode's pymunk Space; robots are addressed by their index 0..N-1."""

    def __init__(self, config: NavigationConfig, positions: np.ndarray) -> None:
        self.config = config
        self.space = pymunk.Space()
        self.space.damping = (1.0 - config.drag) ** (1.0 / DRAG_INTERVAL)
        self.space.collision_slop = 0.05 * config.agent_radius
        shape_elasticity = math.sqrt(config.elasticity)
        self._add_static_shapes(shape_elasticity)
        bodies = []
        for x, y in positions.tolist():
            body = pymunk.Body(config.agent_mass, math.inf)
            body.position = (x, y)
            shape = pymunk.Circle(body, config.agent_radius)
            shape.elasticity = shape_elasticity
            shape.friction = 0.0
            self.space.add(body, shape)
            bodies.append(body)
        self._bodies = bodies
        self._attach_batch_buffers()
        self.positions = np.array(positions, dtype=np.float64)
        self.velocities = np.zeros_like(self.positions)

    def __getstate__(self) -> dict:
        """Pickle support (SuperSuit copies envs with cloudpickle): drop the cffi buffers.

        pymunk pickles the space without its cached contact impulses, so a copy taken mid-contact
        may continue slightly differently from the original; a copy before the first step, or
        between contacts, continues identically.
        """
        state = self.__dict__.copy()
        for key in ("_rows", "_n_records", "_force_records", "_position_index",
                    "_velocity_index", "_read_buffer", "_write_buffer"):
            del state[key]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._attach_batch_buffers()

    def _attach_batch_buffers(self) -> None:
        """Map robots to pymunk's native body order and allocate the batch buffers.

        The write buffer is bound once to ``_force_records``, so a step only fills that array;
        pymunk reads it again in every substep. The read buffer is filled by pymunk and never
        given external memory (pymunk may reallocate it).
        """
        self._rows = self._agent_rows(self._bodies)
        self._force_records = np.zeros((self._n_records, 2))
        self._write_buffer = NativeBuffer()
        self._write_buffer.set_float_buf(self._force_records)
        self._read_buffer = NativeBuffer()
        # Flat indices of each robot's (x, y) position and velocity in the state records.
        layout = batch.get_body_layout(_STATE_FIELDS)
        first = self._rows[:, None] * layout.float_stride + np.arange(2)
        self._position_index = first + layout[batch.BodyFields.POSITION][0]
        self._velocity_index = first + layout[batch.BodyFields.VELOCITY][0]

    def step(self, forces: np.ndarray) -> None:
        """Apply `forces` (N, 2) during every substep, then refresh positions and velocities."""
        self._force_records[self._rows] = forces
        dt = self.config.substep_dt
        for _ in range(self.config.substeps):
            # pymunk clears body forces after each step, so they are set before each substep.
            batch.set_space_bodies(self.space, _FORCE_FIELDS, self._write_buffer)
            self.space.step(dt)
        self._read_state()

    def _read_state(self) -> None:
        """Copy every robot's position and velocity out of pymunk, one gather each."""
        self._read_buffer.clear()
        batch.get_space_bodies(self.space, _STATE_FIELDS, self._read_buffer)
        records = np.frombuffer(self._read_buffer.float_buf(), dtype=np.float64)
        self.positions = records[self._position_index]
        self.velocities = records[self._velocity_index]

    def _agent_rows(self, bodies: list[pymunk.Body]) -> np.ndarray:
        """Row of each robot (by index) in pymunk's native body order used by pymunk.batch."""
        ids = NativeBuffer()
        batch.get_space_bodies(self.space, batch.BodyFields.BODY_ID, ids)
        native_ids = np.frombuffer(ids.int_buf(), dtype=np.uintp)
        self._n_records = len(native_ids)
        row_of_id = {body_id: row for row, body_id in enumerate(native_ids.tolist())}
        return np.array([row_of_id[body.id] for body in bodies], dtype=np.intp)

    def _add_static_shapes(self, elasticity: float) -> None:
        cfg = self.config
        static = self.space.static_body
        shapes: list[pymunk.Shape] = []
        if cfg.walls:
            h = cfg.half_size
            t = max(h, 1.0)  # wall thickness, outside the square
            for x0, y0, x1, y1 in ((-h - t, -h - t, h + t, -h), (-h - t, h, h + t, h + t),
                                   (-h - t, -h, -h, h), (h, -h, h + t, h)):
                shapes.append(pymunk.Poly(static, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]))
        for x, y, r in cfg.disc_obstacles:
            shapes.append(pymunk.Circle(static, r, offset=(x, y)))
        for x0, y0, x1, y1 in cfg.box_obstacles:
            shapes.append(pymunk.Poly(static, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]))
        for shape in shapes:
            shape.elasticity = elasticity
            shape.friction = 0.0
        if shapes:
            self.space.add(*shapes)
