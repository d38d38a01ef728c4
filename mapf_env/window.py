"""A window for ``render_mode="human"``: the frames of `mapf_env.frame` shown with pygame.

pygame is not a core dependency (the ``human`` extra): it is imported only when an env is made
with ``render_mode="human"``, and its absence is a ModuleNotFoundError naming the extra. The
window opens at the first frame (the env shows one at every ``reset`` and ``step``, as
PettingZoo's and Gymnasium's envs do in human mode) and waits between frames to keep the env's
``render_fps``; window events are pumped each frame, so the window stays responsive, and
closing it ends nothing but the window. Where no display can be opened (no X server or
Wayland, e.g. over SSH or in CI), the first frame raises `DisplayUnavailableError` in one
line; headless tests use SDL's dummy driver (``SDL_VIDEODRIVER=dummy``), which draws into
memory.
"""

from __future__ import annotations

import os
import types

import numpy as np

HUMAN_EXTRA_HINT = 'pip install "mapf-env[human]" (pygame)'


class DisplayUnavailableError(RuntimeError):
    """``render_mode="human"`` could not open a window (no display)."""


def import_pygame() -> types.ModuleType:
    """pygame, imported quietly, or ModuleNotFoundError naming the ``human`` extra."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # no banner on stdout
    try:
        import pygame
    except ImportError as error:
        raise ModuleNotFoundError(f"render_mode='human' needs pygame: {HUMAN_EXTRA_HINT}; or "
                                  "use render_mode='rgb_array' and mapf_env.video for videos",
                                  name="pygame") from error
    return pygame


class HumanWindow:
    """One pygame window showing RGB frames at a fixed rate.

    Args:
        title: the window's caption.
        fps: frames per second to keep (> 0); `show` waits for the rest of each frame's time.
    """

    def __init__(self, title: str, fps: float) -> None:
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        self._pygame = import_pygame()
        self._title, self._fps = title, float(fps)
        self._screen = None
        self._clock = None

    @property
    def is_open(self) -> bool:
        """Whether the window is open (after the first `show`, before `close`)."""
        return self._screen is not None

    def show(self, frame: np.ndarray) -> None:
        """Draw an (H, W, 3) uint8 RGB frame in the window, opening it first if needed."""
        pygame = self._pygame
        height, width = frame.shape[:2]
        if self._screen is None or self._screen.get_size() != (width, height):
            self._open(width, height)
        surface = pygame.surfarray.make_surface(np.ascontiguousarray(frame.transpose(1, 0, 2)))
        self._screen.blit(surface, (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        self._clock.tick(self._fps)

    def close(self) -> None:
        """Close the window (nothing when none is open)."""
        if self._screen is not None:
            self._pygame.display.quit()
            self._screen = None

    def _open(self, width: int, height: int) -> None:
        pygame = self._pygame
        try:
            pygame.display.init()
            self._screen = pygame.display.set_mode((width, height))
        except pygame.error as error:
            display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
            where = f"DISPLAY={display}" if display else "no DISPLAY or WAYLAND_DISPLAY is set"
            raise DisplayUnavailableError(
                f"render_mode='human' could not open a window ({error}; {where}): run it where "
                "there is a display, or use render_mode='rgb_array' and mapf_env.video"
                ) from None
        pygame.display.set_caption(self._title)
        self._clock = pygame.time.Clock()
