"""The one place that imports mujoco: headless EGL rendering is chosen before the import.

`MUJOCO_GL` must be set before mujoco is first imported (unset, it tries glfw
and fails without a display). An explicit value (e.g. osmesa) is respected.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402

__all__ = ["mujoco"]
