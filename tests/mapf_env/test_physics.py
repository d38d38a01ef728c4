"""Physics robustness: maximal random forces for a long time, crowded, with obstacles."""

from __future__ import annotations

import numpy as np

import mapf_env

DISCS = ((0.3, 0.3, 0.15), (-0.5, 0.4, 0.1))
BOXES = ((-0.2, -0.7, 0.3, -0.5), (0.5, -0.2, 0.7, 0.1))


def test_ten_thousand_steps_of_maximal_forces_with_100_agents() -> None:
    env = mapf_env.parallel_env(n_agents=100, max_cycles=10_000, disc_obstacles=DISCS,
                                box_obstacles=BOXES)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    cfg = env.config
    r = cfg.agent_radius
    discs = np.array(DISCS)
    boxes = np.array(BOXES)
    # Centres never cross a wall or enter an obstacle; surfaces may overlap briefly on first
    # contact (discrete collision detection), by well under half a radius.
    tolerance = 0.5 * r
    worst_wall, worst_obstacle = 0.0, 0.0
    for step in range(10_000):
        forces = rng.choice([-1.0, 1.0], size=(100, 2))
        observations, *_ = env.step(dict(zip(env.possible_agents, forces, strict=True)))
        if step % 10 == 0 or step == 9_999:
            p = env.positions
            assert np.isfinite(p).all() and np.isfinite(env.velocities).all()
            obs = np.stack(list(observations.values()))
            assert np.isfinite(obs).all()
            worst_wall = max(worst_wall, float(np.abs(p).max() - (cfg.half_size - r)))
            centre = np.linalg.norm(p[:, None] - discs[None, :, :2], axis=2)
            worst_obstacle = max(worst_obstacle, float((discs[:, 2] + r - centre).max()))
            nearest = np.clip(p[:, None], boxes[None, :, :2], boxes[None, :, 2:])
            box_gap = np.linalg.norm(p[:, None] - nearest, axis=2)  # 0 when inside
            worst_obstacle = max(worst_obstacle, float((r - box_gap).max()))
    assert worst_wall < tolerance, worst_wall
    assert worst_obstacle < tolerance, worst_obstacle
