"""render_mode="human": the frames in a pygame window, the extra and the display checked.

Headless: SDL's dummy video driver gives pygame a display in memory, so the window's pixels
can be read back. Skipped without pygame (the ``human`` extra), except the test of the error
that names it.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import mapf_env


@pytest.fixture
def pygame(monkeypatch: pytest.MonkeyPatch):
    """Pygame on SDL's dummy display."""
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    return pytest.importorskip("pygame", reason="the human extra (pygame) is not installed")


def _window_pixels(pygame) -> np.ndarray:
    """The display surface as an (H, W, 3) RGB array."""
    return pygame.surfarray.array3d(pygame.display.get_surface()).transpose(1, 0, 2)


def test_the_window_shows_the_rgb_array_frames_at_reset_and_every_step(pygame) -> None:
    human = mapf_env.parallel_env(n_agents=5, render_mode="human", render_resolution=96)
    frames = mapf_env.parallel_env(n_agents=5, render_mode="rgb_array", render_resolution=96)
    human.reset(seed=4)
    frames.reset(seed=4)
    np.testing.assert_array_equal(_window_pixels(pygame), frames.render())
    assert pygame.display.get_caption()[0] == "mapf_env navigation_v0"
    for _ in range(3):
        actions = {agent: np.array([0.8, -0.5], np.float32) for agent in human.agents}
        human.step(actions)
        frames.step(actions)
        np.testing.assert_array_equal(_window_pixels(pygame), frames.render())
    assert human.render() is None
    human.close()
    assert pygame.display.get_surface() is None
    human.close()  # closing twice is harmless


def test_step_arrays_shows_its_frames_too(pygame) -> None:
    env = mapf_env.parallel_env(n_agents=3, render_mode="human", render_resolution=64)
    env.reset(seed=0)
    before = _window_pixels(pygame).copy()
    env.step_arrays(np.ones((3, 2)))
    env.step_arrays(np.ones((3, 2)))
    assert not np.array_equal(before, _window_pixels(pygame))
    env.close()


def test_without_pygame_the_error_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pygame", None)
    with pytest.raises(ModuleNotFoundError, match=r"render_mode='human' needs pygame: pip "
                                                  r'install "mapf-env\[human\]"'):
        mapf_env.parallel_env(n_agents=2, render_mode="human")
    mapf_env.parallel_env(n_agents=2, render_mode="rgb_array")  # the other modes need nothing


def test_without_a_display_the_first_frame_fails_in_one_line() -> None:
    """No X server (DISPLAY unset, SDL on its X11 driver): one line, naming what is missing."""
    pytest.importorskip("pygame", reason="the human extra (pygame) is not installed")
    code = ("import mapf_env\nenv = mapf_env.parallel_env(n_agents=2, render_mode='human')\n"
            "try:\n    env.reset(seed=0)\nexcept RuntimeError as error:\n"
            "    print(type(error).__name__, error)\n")
    env = {"PATH": "/usr/bin:/bin", "SDL_VIDEODRIVER": "x11", "PYTHONPATH": sys.path[0]}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            env=env, timeout=120, check=True)
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 1, result.stdout
    assert lines[0].startswith("DisplayUnavailableError render_mode='human' could not open a "
                               "window"), lines
    assert "no DISPLAY or WAYLAND_DISPLAY is set" in lines[0]
    assert "render_mode='rgb_array'" in lines[0]


def test_gymnasium_view_has_the_human_mode(pygame) -> None:
    import gymnasium

    env = gymnasium.make("mapf_env/Navigation-v0", n_agents=2, render_mode="human",
                         render_resolution=64)
    env.reset(seed=0)
    assert _window_pixels(pygame).shape == (64, 64, 3)
    env.close()
