"""The rigid-body simulation: a pymunk Space with walls, static obstacles and disc robots.

Why one module above 450 lines: `PhysicsWorld` is one object, the Space and its bodies; its
containment backstop (``_keep_clear`` and the geometry under it, about 200 lines) reads and
rewrites those bodies' state within the step, so it lives beside them.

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
- walls are thick static boxes outside the square, so that fast robots cannot tunnel through,
  with backing boxes one radius behind their surfaces (see below);
- pymunk's default collision slop (0.1 world units) is far larger than a robot, so it is set
  to a small fraction of the radius.

Containment guarantee. After every step, every robot's centre is at least
``(1 - penetration_tolerance) * agent_radius`` (r/2 by default) inside the walls and at least
that far outside every obstacle, whatever the actions and the number of robots. pymunk alone
does not ensure this under crowd pressure, for two reasons measured with 50-200 robots all
pushing at full force into a corner or a wall:

1. *Energy gain in dense piles.* With restitution 1 (elastic, the thesis' choice) pymunk's
   sequential-impulse solver (10 iterations) cannot satisfy a pile's stacked contacts and
   bounces together; the pile gains energy and single robots are kicked out at 2-10 world
   units/s (terminal speed at full force: 0.19). Such a kick carries a robot 2-12 radii into
   a wall within one substep, and pymunk's penetration correction gives back about 15% of the
   overlap per substep while the pile keeps pushing. Worst penetration of a robot's surface
   into a wall over 600 steps into a corner (pymunk alone, 2 seeds): 0.26-0.32 radius with
   10-20 robots, 0.9-1.9 radii with 50-200. Restitution 0.9 would keep it below 0.32 radius
   at every N (the pile stays below 0.45 units/s), but the thesis asks for elastic contacts.
   40 solver iterations still give 0.6-1.4 radii at 50-200 robots; faster or slower
   penetration correction (collision_bias 1e-4 ... 0.5: 1.2-2.3 radii with 200 robots) and
   contact persistence 1 or 10 (1.1-1.9) do not help either.
2. *A seam in the corners.* The walls are four boxes that abut in the corners, so near a
   corner the nearest face of, say, the right wall box is its top face y = half_size, shared
   with the top wall. A robot driven into the right wall near the corner, whose centre got
   past the wall surface, was pushed along that seam instead of back out, slid inside the
   wall at drive speed and left the world at its far end (50 robots, all pushing (+1, +1):
   largest |coordinate| 4.04 after 800 steps; 200 robots: hundreds of units). Backing boxes
   that span the whole outer extent one radius behind the wall surfaces (they overlap each
   other in the corners, so they have no such interior face) push such a robot straight
   back: worst penetration 7 radii instead of 1272 (50 robots into a corner, 2000 steps, 3
   seeds; 1.5-1.9 instead of up to 613 with 200 robots). Only a robot whose centre has
   crossed a wall surface reaches them, so no other trajectory changes (bit-identical in 120
   ordinary episodes; tests/mapf_env/test_containment.py checks one with wall contacts).

The guarantee itself comes from a backstop after every step (`PhysicsWorld._keep_clear`). A
robot offends when its centre ends closer than the clearance to a wall or an obstacle, or when
the straight path from its previous centre to its new one passes through an obstacle (a crowd
pushed it right through a thin box or a small disc within one step: 34 of 100 robots crossed
a 0.001-wide barrier at 5 times full force before this test). An offending robot is projected
back to the clearance along the wall's normal, along a disc's radius, or out through the face
of a box that its path entered, i.e. always on the side it came from; the velocity component
into the surface is removed, and only those bodies are written back into pymunk. Where a
projection lands in another obstacle (obstacles touching each other or a wall), the robot goes
back to its previous position, which satisfied the guarantee, at rest. Ordinary contacts
overlap by less than 0.3 radius (maximal random forces, 200 robots), below the default
tolerance, and an ordinary path never crosses an obstacle, so the backstop never acts on them
and ordinary trajectories are unchanged. Its cost: two reductions per step without obstacles
(about 2 us); with obstacles a dense (M + K, N) test, and a segment test for the robots that
moved at least twice the clearance (about 20 us at N = 20 with 4 obstacles).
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
_VELOCITY_FIELDS = batch.BodyFields.VELOCITY


class NativeBuffer(batch.Buffer):
    """A `pymunk.batch.Buffer` that frees its native arrays when it is garbage-collected.

    pymunk 7.4's Buffer allocates two C arrays (``pmFloatArrayNew`` / ``pmIntArrayNew``, the
    float records and the body ids) and never frees them, nor the internal storage that
    ``set_float_buf`` / ``set_int_buf`` replace with external memory. A world allocates three
    buffers, so every ``reset()`` leaked about 0.5 KB plus the records read into them, some
    50 B per robot (measured: 537 B per reset at 2 robots, 3.1 KB per reset and step at 50).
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
        self._set_clearances()
        self.corrections = 0
        """Robot-steps the containment backstop has corrected since this world was built."""

    def _set_clearances(self) -> None:
        """Precompute the free-space bounds of the containment guarantee (module docstring)."""
        cfg = self.config
        clearance = (1.0 - cfg.penetration_tolerance) * cfg.agent_radius
        self.clearance = clearance
        """Distance every robot centre keeps from walls and obstacle surfaces after a step."""
        self._wall_limit = cfg.half_size - clearance if cfg.walls else math.inf
        discs = np.array(cfg.disc_obstacles, dtype=np.float64).reshape(-1, 3)
        self._disc_centres = discs[:, :2]
        self._disc_reach = discs[:, 2] + clearance
        # (M, 1) and (K, 1) columns that broadcast against a row of n robots
        self._disc_columns = (discs[:, :1], discs[:, 1:2],
                              (self._disc_reach * self._disc_reach)[:, None])
        boxes = np.array(cfg.box_obstacles, dtype=np.float64).reshape(-1, 4)
        self._box_low = boxes[:, :2] - clearance
        self._box_high = boxes[:, 2:] + clearance
        self._box_columns = (self._box_low[:, :1], self._box_low[:, 1:],
                             self._box_high[:, :1], self._box_high[:, 1:])
        self._obstacles = bool(len(discs) or len(boxes))
        # every obstacle's own bounding box, as (M + K, 1) columns x_min, y_min, x_max, y_max
        bounds = np.concatenate([np.concatenate([discs[:, :2] - discs[:, 2:],
                                                 discs[:, :2] + discs[:, 2:]], axis=1),
                                 boxes])
        self._obstacle_bounds = tuple(bounds[:, k:k + 1] for k in range(4))
        # Only a robot that moved at least 2 * clearance can cross an obstacle's interior and
        # end clear of it on both sides (the tiny floor keeps "moved at all" when it is 0).
        self._min_crossing_sq = max((2.0 * clearance) ** 2, np.finfo(np.float64).tiny)

    def __getstate__(self) -> dict:
        """Pickle support (SuperSuit copies envs with cloudpickle): drop the cffi buffers.

        pymunk pickles the space without its cached contact impulses, so a copy taken mid-contact
        may continue slightly differently from the original; a copy before the first step, or
        between contacts, continues identically.
        """
        state = self.__dict__.copy()
        for key in ("_rows", "_n_records", "_force_records", "_position_index",
                    "_velocity_index", "_read_buffer", "_write_buffer", "_velocity_records",
                    "_velocity_buffer"):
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
        # written by `halt`; rows that are not robots (the static body) keep velocity 0
        self._velocity_records = np.zeros((self._n_records, 2))
        self._velocity_buffer = NativeBuffer()
        self._velocity_buffer.set_float_buf(self._velocity_records)
        # Flat indices of each robot's (x, y) position and velocity in the state records.
        layout = batch.get_body_layout(_STATE_FIELDS)
        first = self._rows[:, None] * layout.float_stride + np.arange(2)
        self._position_index = first + layout[batch.BodyFields.POSITION][0]
        self._velocity_index = first + layout[batch.BodyFields.VELOCITY][0]

    def step(self, forces: np.ndarray) -> None:
        """Apply `forces` (N, 2) during every substep, then refresh positions and velocities.

        Afterwards every robot satisfies the containment guarantee (module docstring).
        """
        self._force_records[self._rows] = forces
        dt = self.config.substep_dt
        for _ in range(self.config.substeps):
            # pymunk clears body forces after each step, so they are set before each substep.
            batch.set_space_bodies(self.space, _FORCE_FIELDS, self._write_buffer)
            self.space.step(dt)
        previous = self.positions
        self._read_state()
        self._keep_clear(previous)

    def halt(self, robots: np.ndarray) -> None:
        """Set the velocity of the robots where `robots` (N,) bool is True to zero.

        The hard-contact rule ``on_collision="stop"`` (`NavigationConfig`): the env calls it
        after a step with the robots in collision. Positions are untouched, so the containment
        guarantee still holds. Every robot's velocity goes back into pymunk in one batch write
        (the others' unchanged, bit for bit); nothing is written when no robot is halted.
        """
        if not robots.any():
            return
        self.velocities = np.where(robots[:, None], 0.0, self.velocities)
        self._velocity_records[self._rows] = self.velocities
        batch.set_space_bodies(self.space, _VELOCITY_FIELDS, self._velocity_buffer)

    def respawn(self, robots: np.ndarray, positions: np.ndarray) -> None:
        """Move the robots of the (k,) indices `robots` to `positions` (k, 2), at rest.

        ``contact_response="respawn"`` (`NavigationConfig`): the env calls it with new starts
        that are clear of every robot and obstacle, so the containment guarantee holds. One
        pymunk write per moved body (k is the few robots whose attempt ended).
        """
        for row, (x, y) in zip(robots.tolist(), positions.tolist(), strict=True):
            body = self._bodies[row]
            body.position = (x, y)
            body.velocity = (0.0, 0.0)
        self.positions = self.positions.copy()
        self.velocities = self.velocities.copy()
        self.positions[robots] = positions
        self.velocities[robots] = 0.0

    def _keep_clear(self, previous: np.ndarray) -> None:
        """The containment backstop: put robots that went too deep back to the clearance.

        `previous` (N, 2) are the positions before the step, which satisfied the guarantee.
        A robot offends when its centre ends closer than the clearance to a wall or an
        obstacle, or when the straight segment from its previous centre to its new one passes
        through an obstacle (it was pushed through a thin one within the step). Only a robot
        that moved at least twice the clearance can do the latter, so the segment test runs
        for those alone. The checks are a few whole-array numpy calls; the projection, per
        body writes into pymunk included, runs only for offending robots, which ordinary
        steps never have.
        """
        positions = self.positions
        limit = self._wall_limit
        if positions.max() <= limit and -positions.min() <= limit and not self._obstacles:
            return  # the common case without obstacles: two reductions
        bad = self._violations(positions)
        if self._obstacles:
            moved = positions - previous
            far = (moved[:, 0] * moved[:, 0] + moved[:, 1] * moved[:, 1]
                   >= self._min_crossing_sq) & ~bad
            if far.any():
                rows = np.flatnonzero(far)
                bad[rows[self._crossings(previous[rows], positions[rows])]] = True
        if not bad.any():
            return
        rows = np.flatnonzero(bad)
        fixed, velocity = self._project(positions[rows], self.velocities[rows], previous[rows])
        stuck = self._violations(fixed)  # a projection landed in another obstacle or a wall
        if self._obstacles:
            stuck |= self._crossings(previous[rows], fixed)
        fixed[stuck] = previous[rows[stuck]]
        velocity[stuck] = 0.0
        for row, (x, y), (vx, vy) in zip(rows.tolist(), fixed.tolist(), velocity.tolist(),
                                         strict=True):
            body = self._bodies[row]
            body.position = (x, y)
            body.velocity = (vx, vy)
        self.positions[rows] = fixed
        self.velocities[rows] = velocity
        self.corrections += len(rows)

    def _violations(self, points: np.ndarray) -> np.ndarray:
        """(n,) True where a centre is closer than the clearance to a wall or an obstacle.

        Obstacles are tested densely, (M + K, n) arrays, as in `mapf_env.lidar`: worlds hold
        a few obstacles, and one comparison per coordinate is cheaper than any index.
        """
        x, y = points[:, 0], points[:, 1]
        bad = np.maximum(np.abs(x), np.abs(y)) > self._wall_limit
        if len(self._disc_reach):
            disc_x, disc_y, reach_sq = self._disc_columns
            dx = x - disc_x  # (M, n)
            dy = y - disc_y
            bad |= (dx * dx + dy * dy < reach_sq).any(axis=0)
        if len(self._box_low):
            x_min, y_min, x_max, y_max = self._box_columns
            bad |= ((x > x_min) & (x < x_max) & (y > y_min) & (y < y_max)).any(axis=0)
        return bad

    def _crossings(self, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """(n,) True where the segment start -> end passes through an obstacle's interior.

        The obstacles themselves, not grown by the clearance: a robot grazing an obstacle in
        an ordinary step keeps its centre about a radius from it, so only a robot pushed
        through one is caught. Discs: the point of the segment nearest the centre; boxes: the
        slab method, as the LIDAR casts rays.
        """
        hit = np.zeros(len(start), dtype=bool)
        # first the segments' bounding boxes against the obstacles': usually none overlap
        low, high = np.minimum(start, end), np.maximum(start, end)
        x_min, y_min, x_max, y_max = self._obstacle_bounds
        if not ((low[:, 0] < x_max) & (high[:, 0] > x_min)
                & (low[:, 1] < y_max) & (high[:, 1] > y_min)).any():
            return hit
        step = end - start
        if len(self._disc_reach):
            offset = self._disc_centres[:, None, :] - start  # (M, n, 2)
            length_sq = np.maximum(np.einsum("nk,nk->n", step, step), 1e-300)
            t = np.clip(np.einsum("mnk,nk->mn", offset, step) / length_sq, 0.0, 1.0)
            nearest = offset - t[:, :, None] * step  # centre minus the nearest point
            radius = self._disc_reach - self.clearance
            hit |= (np.einsum("mnk,mnk->mn", nearest, nearest) < (radius * radius)[:, None]
                    ).any(axis=0)
        if len(self._box_low):
            t_enter, t_exit, _ = _slabs(start, step, self._box_low + self.clearance,
                                        self._box_high - self.clearance)
            hit |= ((t_enter < t_exit) & (t_enter < 1.0) & (t_exit > 0.0)).any(axis=0)
        return hit

    def _project(self, points: np.ndarray, velocity: np.ndarray, came_from: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Move offending robots (n, 2) to the clearance; remove velocity into the surface.

        Obstacles first, one at a time (a world holds a few), then the walls. A robot whose
        centre ended within the clearance of a disc goes out along the disc's radius through
        its centre, if that is on the side it came from; otherwise (past the disc's middle, or
        pushed right through) out through the point where its path from `came_from` entered
        the grown disc. A box sends it out through the face of the grown box that its path
        from `came_from` entered, so a deep push never flips it through a thin box. Returns
        new arrays.
        """
        points = points.copy()
        velocity = velocity.copy()
        for centre, reach in zip(self._disc_centres, self._disc_reach, strict=True):
            offset = points - centre
            inside = np.einsum("nk,nk->n", offset, offset) < reach * reach
            radius = reach - self.clearance
            back = came_from - centre
            step = points - came_from
            length_sq = np.maximum(np.einsum("nk,nk->n", step, step), 1e-300)
            t = np.clip(-np.einsum("nk,nk->n", back, step) / length_sq, 0.0, 1.0)
            nearest = back + t[:, None] * step
            crossed = np.einsum("nk,nk->n", nearest, nearest) < radius * radius
            hit = inside | crossed
            if not hit.any():
                continue
            out = offset[hit]
            entry = _circle_entry(back[hit], step[hit], reach)  # where the path came in
            # ended clear of it (pushed right through) or past its middle: the entry point
            use_entry = ~inside[hit] | (np.einsum("nk,nk->n", out, back[hit]) <= 0.0)
            out[use_entry] = entry[use_entry]  # never zero: the path starts outside
            normal = out / np.sqrt(np.einsum("nk,nk->n", out, out))[:, None]
            # a relative 1e-9 beyond the reach, so that rounding cannot leave it inside
            points[hit] = centre + normal * (reach * (1.0 + 1e-9))
            inward = np.minimum(np.einsum("nk,nk->n", velocity[hit], normal), 0.0)
            velocity[hit] -= inward[:, None] * normal
        for low, high in zip(self._box_low, self._box_high, strict=True):
            step = points - came_from
            entered_axis = _slabs(came_from, step, low[None], high[None])[2][0]
            inside = np.all((points > low) & (points < high), axis=1)
            t_in, t_out, _ = _slabs(came_from, step, low[None] + self.clearance,
                                    high[None] - self.clearance)
            crossed = (t_in[0] < t_out[0]) & (t_in[0] < 1.0) & (t_out[0] > 0.0)
            hit = inside | crossed
            if not hit.any():
                continue
            rows = np.flatnonzero(hit)
            axis = entered_axis[rows]
            into = step[rows, axis] > 0.0  # entered through the low face of that axis
            points[rows, axis] = np.where(into, low[axis], high[axis])
            v = velocity[rows, axis]
            velocity[rows, axis] = np.where(into, np.minimum(v, 0.0), np.maximum(v, 0.0))
        limit = self._wall_limit
        over, under = points > limit, points < -limit
        velocity[over] = np.minimum(velocity[over], 0.0)
        velocity[under] = np.maximum(velocity[under], 0.0)
        np.clip(points, -limit, limit, out=points)
        return points, velocity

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
        """Walls, obstacles, then the walls' backing boxes (module docstring, point 2).

        The four wall boxes abut in the corners, as they always have; the four backing boxes,
        added last, span the whole outer extent one agent radius behind the wall surfaces.
        Only a robot whose centre has crossed a wall surface reaches a backing box, so a
        robot in ordinary contact with a wall meets exactly the shapes, in exactly the order,
        it met before they were added (its trajectory is bit-identical; tested).
        """
        cfg = self.config
        static = self.space.static_body
        boxes: list[tuple[float, float, float, float]] = []
        if cfg.walls:
            h = cfg.half_size
            t = max(h, 1.0)  # wall thickness, outside the square
            boxes += [(-h - t, -h - t, h + t, -h), (-h - t, h, h + t, h + t),
                      (-h - t, -h, -h, h), (h, -h, h + t, h)]
        shapes: list[pymunk.Shape] = [_box(static, box) for box in boxes]
        for x, y, r in cfg.disc_obstacles:
            shapes.append(pymunk.Circle(static, r, offset=(x, y)))
        shapes += [_box(static, box) for box in cfg.box_obstacles]
        shapes += [_box(static, box) for box in self._backing_boxes()]
        for shape in shapes:
            shape.elasticity = elasticity
            shape.friction = 0.0
        if shapes:
            self.space.add(*shapes)

    def _backing_boxes(self) -> list[tuple[float, float, float, float]]:
        """The walls' backing boxes: the whole outer extent, one agent radius behind the walls.

        They overlap each other in the corners, so none has a face inside another.
        """
        cfg = self.config
        if not cfg.walls:
            return []
        far = cfg.half_size + max(cfg.half_size, 1.0)
        near = cfg.half_size + cfg.agent_radius
        return [(-far, -far, far, -near), (-far, near, far, far), (-far, -far, -near, far),
                (near, -far, far, far)]


def _box(body: pymunk.Body, box: tuple[float, float, float, float]) -> pymunk.Poly:
    """An axis-aligned box (x_min, y_min, x_max, y_max) as a pymunk polygon on `body`."""
    x0, y0, x1, y1 = box
    return pymunk.Poly(body, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)])


_HUGE = 1e200
"""Stand-in for 1/0 along a segment parallel to an axis (see `mapf_env.lidar`)."""


def _slabs(start: np.ndarray, step: np.ndarray, low: np.ndarray, high: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slab method for the segments start + t * step (n, 2) against the boxes (K, 2) corners.

    Returns (K, n) arrays: t_enter and t_exit, the parameters at which each segment's line
    enters and leaves each (open) box, and the axis (0 = x, 1 = y) through whose face it
    enters. A segment meets a box's interior where t_enter < t_exit, t_enter < 1 and
    t_exit > 0. A zero step component uses the reciprocal _HUGE, as the LIDAR does.
    """
    inverse = 1.0 / np.where(step == 0.0, 1.0 / _HUGE, step)  # (n, 2)
    to_low = (low[:, None, :] - start) * inverse  # (K, n, 2)
    to_high = (high[:, None, :] - start) * inverse
    near = np.minimum(to_low, to_high)
    far = np.maximum(to_low, to_high)
    axis = np.argmax(near, axis=2)
    return near.max(axis=2), far.min(axis=2), axis


def _circle_entry(start: np.ndarray, step: np.ndarray, radius: float) -> np.ndarray:
    """Where the segments start + t * step (n, 2) first reach a circle's radius.

    The segments are relative to the circle's centre and start outside it; where they miss, the
    nearest point to the centre.
    """
    a = np.maximum(np.einsum("nk,nk->n", step, step), 1e-300)
    half_b = np.einsum("nk,nk->n", start, step)
    c = np.einsum("nk,nk->n", start, start) - radius * radius
    root = np.sqrt(np.maximum(half_b * half_b - a * c, 0.0))
    t = np.clip((-half_b - root) / a, 0.0, 1.0)
    return start + t[:, None] * step
