"""The global map: channels, coordinates, visibility of tiny discs, clipping and caching."""

from __future__ import annotations

import numpy as np
import pytest

from mapf_env.global_map import GlobalMapRenderer

S = 64
NO_DISCS = np.zeros((0, 3))
NO_BOXES = np.zeros((0, 4))


def make(*, resolution: int = S, agent_radius: float = 0.02, goal_radius: float = 0.02,
         min_radius_px: float = 1.0, walls: bool = False, discs: np.ndarray = NO_DISCS,
         boxes: np.ndarray = NO_BOXES) -> GlobalMapRenderer:
    """A renderer of the [-1, 1]^2 world."""
    return GlobalMapRenderer(resolution=resolution, half_size=1.0, agent_radius=agent_radius,
                             goal_radius=goal_radius, min_radius_px=min_radius_px, walls=walls,
                             disc_obstacles=discs, box_obstacles=boxes)


def world_at_pixel_centre(row: int, col: int) -> np.ndarray:
    """The world point at the centre of pixel (row, col) of an S-pixel map of [-1, 1]^2."""
    return np.array([(col + 0.5) * 2 / S - 1, 1 - (row + 0.5) * 2 / S])


def reference(points: np.ndarray, radius_px: float) -> np.ndarray:
    """Brute-force coverage image: every pixel against every disc, one at a time."""
    centres = np.arange(S) + 0.5
    out = np.zeros((S, S))
    for x, y in points:
        col, row = (x + 1) * S / 2, (1 - y) * S / 2
        dist = np.hypot(centres[None, :] - col, centres[:, None] - row)
        out = np.maximum(out, np.floor(255 * np.clip(radius_px + 0.5 - dist, 0, 1) + 0.5))
    return out


def test_shape_and_dtype() -> None:
    renderer = make(walls=True)
    renderer.set_goals(np.zeros((3, 2)))
    image = renderer.draw(np.zeros((3, 2)))
    assert image.shape == (S, S, 3)
    assert image.dtype == np.uint8


def test_robot_lights_expected_pixel_on_channel_0_only() -> None:
    renderer = make()
    image = renderer.draw(world_at_pixel_centre(48, 40)[None])
    assert image[48, 40, 0] == 255
    robots = image[..., 0].copy()
    robots[46:51, 38:43] = 0
    assert not robots.any(), "channel 0 lit far from the robot"
    assert not image[..., 1:].any()


def test_axes_x_right_y_up() -> None:
    image = make().draw(np.array([[-0.9, 0.9]]))  # top-left of the world
    rows, cols = np.nonzero(image[..., 0])
    assert rows.max() < S // 4 and cols.max() < S // 4


def test_goals_on_channel_1() -> None:
    renderer = make()
    renderer.set_goals(world_at_pixel_centre(10, 20)[None])
    image = renderer.draw(np.zeros((0, 2)))
    assert image[10, 20, 1] == 255
    assert image[..., 1].sum() == renderer.static_layer[..., 1].sum()
    assert not image[..., [0, 2]].any()


def test_walls_are_a_one_pixel_border_on_channel_2() -> None:
    channel = make(walls=True).draw(np.zeros((0, 2)))[..., 2]
    assert (channel[[0, -1], :] == 255).all() and (channel[:, [0, -1]] == 255).all()
    assert not channel[1:-1, 1:-1].any()
    assert not make(walls=False).draw(np.zeros((0, 2))).any()


def test_disc_obstacle_on_channel_2_with_true_area() -> None:
    image = make(discs=np.array([[0.0, 0.0, 0.25]])).draw(np.zeros((0, 2)))
    channel = image[..., 2]
    assert channel[31:33, 31:33].min() == 255
    assert channel[0, 0] == 0 and channel[32, 50] == 0
    area = channel.sum() / 255
    assert area == pytest.approx(np.pi * 8.0**2, rel=0.02)  # radius 0.25 = 8 px
    assert not image[..., :2].any()


def test_box_obstacle_on_channel_2_exact_coverage() -> None:
    # x in [-0.5, 0) -> columns 16..31; y in [0, 0.25] -> rows 24..31; x_max edge half a pixel.
    boxes = np.array([[-0.5, 0.0, 1 / 64, 0.25]])
    channel = make(boxes=boxes).draw(np.zeros((0, 2)))[..., 2]
    assert (channel[24:32, 16:32] == 255).all()
    assert (channel[24:32, 32] == 128).all()
    channel[24:32, 16:33] = 0
    assert not channel.any()


def test_rasterizer_matches_brute_force() -> None:
    rng = np.random.default_rng(1)
    points = rng.uniform(-1.05, 1.05, (40, 2))
    for radius in (0.02, 0.1):
        image = make(agent_radius=radius).draw(points)[..., 0]
        expected = reference(points, max(radius * S / 2, 1.0))
        np.testing.assert_allclose(image, expected, atol=1)


@pytest.mark.parametrize("layer", ["robots", "goals"])
def test_100_tiny_discs_are_all_visible(layer: str) -> None:
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, (100, 2))
    renderer = make(agent_radius=0.02, goal_radius=0.02)  # 0.64 px, drawn at 1 px
    if layer == "goals":
        renderer.set_goals(points)
        channel = renderer.draw(np.zeros((0, 2)))[..., 1]
    else:
        channel = renderer.draw(points)[..., 0]
    cols = np.clip(((points[:, 0] + 1) * S / 2).astype(int), 0, S - 1)
    rows = np.clip(((1 - points[:, 1]) * S / 2).astype(int), 0, S - 1)
    assert channel[rows, cols].min() >= 128


def test_overlapping_discs_take_the_max_not_the_sum() -> None:
    renderer = make(agent_radius=0.1)
    one = renderer.draw(np.array([[0.1, 0.2]]))
    many = renderer.draw(np.array([[0.1, 0.2]] * 5))
    np.testing.assert_array_equal(one, many)
    near = renderer.draw(np.array([[0.1, 0.2], [0.12, 0.2]]))[..., 0]
    assert near.max() == 255 and (near >= one[..., 0]).all()


def test_discs_outside_the_image_are_clipped() -> None:
    renderer = make(agent_radius=0.05)
    image = renderer.draw(np.array([[1.0, 1.0], [-1.02, 0.0], [5.0, -7.0], [1e6, 1e6]]))
    assert image[0, S - 1, 0] > 0  # the corner robot's quarter disc
    assert image[S // 2, 0, 0] > 0  # the one just past the left edge still shows its rim
    alone = renderer.draw(np.array([[1.0, 1.0], [-1.02, 0.0]]))
    np.testing.assert_array_equal(image, alone)


def test_draw_returns_a_new_array_and_leaves_the_cache_alone() -> None:
    renderer = make(walls=True, discs=np.array([[0.5, 0.5, 0.1]]))
    renderer.set_goals(np.array([[0.3, -0.3]]))
    static = renderer.static_layer.copy()
    positions = np.array([[0.0, 0.0]])
    first = renderer.draw(positions)
    expected = first.copy()
    first[:] = 7
    second = renderer.draw(positions)
    np.testing.assert_array_equal(second, expected)
    assert second is not first
    np.testing.assert_array_equal(renderer.static_layer, static)
    assert not renderer.static_layer.flags.writeable


def test_set_goals_replaces_the_previous_goals() -> None:
    renderer = make()
    renderer.set_goals(np.array([[0.5, 0.5]]))
    renderer.set_goals(np.array([[-0.5, -0.5]]))
    goals = renderer.draw(np.zeros((0, 2)))[..., 1]
    assert goals[: S // 2, S // 2:].sum() == 0 and goals[S // 2:, : S // 2].sum() > 0


def test_deterministic() -> None:
    rng = np.random.default_rng(2)
    goals, positions = rng.uniform(-1, 1, (2, 30, 2))
    images = []
    for _ in range(2):
        renderer = make(walls=True, discs=np.array([[0.2, 0.1, 0.15]]),
                        boxes=np.array([[-0.6, -0.6, -0.3, -0.4]]))
        renderer.set_goals(goals)
        images.append(renderer.draw(positions).tobytes())
    assert images[0] == images[1]


def test_bad_points_shape_raises() -> None:
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        make().draw(np.zeros((3, 3)))
