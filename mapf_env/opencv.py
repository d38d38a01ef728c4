"""OpenCV, imported where it is first needed, with a one-line error when it cannot be.

OpenCV (``opencv-python-headless``) is a dependency of mapf-env, but an install can still
fail to import it: a wheel for another platform, a system library missing for a non-headless
build, a broken reinstall. It draws frames (`mapf_env.frame`), writes and reads back .mp4
videos (`mapf_env.video`) and rasterizes the free space of generated layouts
(`mapf_env.free_space`); ``import mapf_env`` and the env's physics and observations do not
need it. Each of those imports it through `import_cv2`, so a command such as
``mapf-env-demo`` ends with one line saying what to reinstall instead of a traceback.
"""

from __future__ import annotations

import types

from mapf_common.command_line import UserFacingError

__all__ = ["OpenCVUnavailableError", "import_cv2"]


class OpenCVUnavailableError(UserFacingError, ImportError):
    """OpenCV cannot be imported; the message says why and what to reinstall."""


def import_cv2() -> types.ModuleType:
    """The ``cv2`` module, or `OpenCVUnavailableError` naming the cause and the fix."""
    try:
        import cv2
    except ImportError as error:
        raise OpenCVUnavailableError(
            f"OpenCV cannot be imported ({type(error).__name__}: {error}); mapf-env needs it "
            "to draw frames, write videos and lay out generated scenarios: pip install "
            "--force-reinstall opencv-python-headless") from error
    return cv2
