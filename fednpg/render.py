"""Offscreen MuJoCo video for ``fednpg eval --video``: checked to work before any episode runs.

MUJOCO_GL is read by MuJoCo's import (when set) and by gymnasium's renderer, and a backend
that fails half-way leaves PyOpenGL bound to its platform: so each backend is tried in a
child process, and the one that renders is set before this process renders anything.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from msgs_adapter.checks import ConfigError

GL_BACKENDS = ("egl", "osmesa")
_PROBE = "import mujoco; mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 16, 16).render()"


def require_video() -> str:
    """The packages to write mp4, then an offscreen GL backend (``select_gl``); a one-line
    ConfigError saying what is missing. Call it before MuJoCo is imported."""
    _imageio()
    return select_gl()


def select_gl() -> str:
    """MUJOCO_GL if set, else the first of EGL and OSMesa that renders a frame; set in os.environ."""
    given = os.environ.get("MUJOCO_GL")
    failed = []
    for gl in (given,) if given else GL_BACKENDS:
        try:
            probe = subprocess.run([sys.executable, "-W", "ignore", "-c", _PROBE], env={**os.environ, "MUJOCO_GL": gl},
                                   capture_output=True, text=True, timeout=120)
        except subprocess.TimeoutExpired:
            failed.append(f"MUJOCO_GL={gl}: no frame within 120 s")
            continue
        if probe.returncode == 0:
            os.environ["MUJOCO_GL"] = gl
            return gl
        failed.append(f"MUJOCO_GL={gl}: {(probe.stderr.strip().splitlines() or [f'exit {probe.returncode}'])[-1]}")
    raise ConfigError(f"cannot render: no offscreen OpenGL works here ({'; '.join(failed)}); install EGL or OSMesa "
                      f"(apt-get install libegl1 or libosmesa6), or leave out --video")


def video_writer(path: Path, fps: int) -> Any:
    """imageio's ffmpeg writer (frames are appended with ``append_data``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return _imageio().get_writer(path, fps=fps, macro_block_size=1)


def _imageio() -> Any:
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401 - imageio's mp4 backend
    except ImportError:
        raise ConfigError("--video writes mp4 with imageio and imageio-ffmpeg: pip install imageio imageio-ffmpeg "
                          "(or the project's [video] extra)") from None
    return imageio
