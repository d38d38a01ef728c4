"""Frames for people: shape, colours, and that each drawn element shows up where expected."""

from __future__ import annotations

import numpy as np
import pytest

from mapf_env.frame import agent_colors, draw_frame

S = 128
WHITE = np.array([255, 255, 255])
DIRECTIONS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])


def frame(*, positions: np.ndarray | None = None, goals: np.ndarray | None = None,
          lidar: np.ndarray | None = None, on_goal: np.ndarray | None = None,
          walls: bool = False, discs: np.ndarray | None = None,
          boxes: np.ndarray | None = None, lidar_range: float | None = None) -> np.ndarray:
    """A frame of the [-1, 1]^2 world; by default one robot at the origin, goal at (0.5, 0.5)."""
    positions = np.array([[0.0, 0.0]]) if positions is None else positions
    goals = np.array([[0.5, 0.5]]) if goals is None else goals
    n = len(positions)
    return draw_frame(resolution=S, half_size=1.0, positions=positions, goals=goals,
                      agent_radius=0.05, goal_radius=0.05, lidar=lidar,
                      lidar_directions=DIRECTIONS,
                      on_goal=np.zeros(n, bool) if on_goal is None else on_goal, walls=walls,
                      disc_obstacles=np.zeros((0, 3)) if discs is None else discs,
                      box_obstacles=np.zeros((0, 4)) if boxes is None else boxes,
                      lidar_range=lidar_range)


def test_shape_dtype_and_white_background() -> None:
    image = frame()
    assert image.shape == (S, S, 3)
    assert image.dtype == np.uint8
    assert (image[5, 120] == WHITE).all()  # far from robot, goal and the line between


def test_robot_has_its_agent_colour_in_rgb_order() -> None:
    image = frame()
    centre = image[S // 2, S // 2].astype(int)
    assert (centre != WHITE).any()
    np.testing.assert_allclose(centre, agent_colors(1)[0], atol=2)


def test_goal_ring_in_agent_colour() -> None:
    image = frame(positions=np.array([[-0.5, -0.5]]))
    ring = image[32 - 3 : 32 + 4, 96 - 3 : 96 + 4].reshape(-1, 3).astype(int)  # around (0.5, 0.5)
    colour = agent_colors(1)[0].astype(int)
    assert np.abs(ring - colour).sum(axis=1).min() < 30


def test_agent_colours_are_distinct() -> None:
    colours = agent_colors(50)
    assert colours.shape == (50, 3) and colours.dtype == np.uint8
    assert len({tuple(c) for c in colours}) == 50


def test_lidar_rays_change_the_image_along_the_ray() -> None:
    lidar = np.full((1, 4), 0.5)
    without, with_rays = frame(), frame(lidar=lidar)
    assert (without != with_rays).any()
    # Ray 0 points along +x: halfway along it (x = 0.25, y = 0) is pixel (63.5, 80).
    assert (with_rays[63:65, 80] != WHITE).any(axis=-1).any()
    assert (without[63:65, 80] == WHITE).all()


def test_hit_dots_only_where_a_ray_is_shorter_than_the_range() -> None:
    lidar = np.array([[0.5, 0.8, 0.8, 0.8]])
    plain = frame(lidar=lidar)
    dotted = frame(lidar=lidar, lidar_range=0.8)
    changed = np.argwhere((plain != dotted).any(axis=-1))
    assert len(changed)
    # Only around ray 0's end, x = 0.5, y = 0 -> pixel (63.5, 96).
    assert np.abs(changed - [63.5, 95.5]).max() < 5


def test_walls_obstacles_and_on_goal_are_drawn() -> None:
    assert (frame(walls=True)[0, 0] < 100).all()
    image = frame(discs=np.array([[-0.5, 0.5, 0.1]]), boxes=np.array([[0.4, -0.6, 0.6, -0.4]]))
    grey = image[[32, 96], [32, 96]].astype(int)
    assert (np.abs(grey - grey[:, :1]) < 3).all() and (grey < 200).all()
    outlined = frame(on_goal=np.array([True]))
    assert (outlined != frame()).any()


def test_many_agents_and_offscreen_shapes_do_not_crash() -> None:
    rng = np.random.default_rng(0)
    positions = rng.uniform(-1.2, 1.2, (200, 2))
    image = frame(positions=positions, goals=rng.uniform(-1, 1, (200, 2)),
                  lidar=rng.uniform(0, 0.2, (200, 4)), on_goal=rng.random(200) < 0.5,
                  walls=True, lidar_range=0.15)
    assert image.shape == (S, S, 3)


def test_bad_lidar_shape_raises() -> None:
    with pytest.raises(ValueError, match="lidar"):
        frame(lidar=np.zeros((1, 3)))
