"""Offscreen pictures of the twin: MuJoCo's renderer into a PNG, headless.

MuJoCo picks its OpenGL backend from $MUJOCO_GL when it is first imported; `ensure_headless_gl`
sets EGL (Mesa's, from Debian's libegl1-mesa) unless the caller chose one, so it must run
before anything imports mujoco. (OSMesa with the PyOpenGL that mujoco installs here fails to
make its context current; EGL works without a display.)
"""

from __future__ import annotations

import os
import struct
import sys
import zlib

HEADLESS_GL = "egl"


def ensure_headless_gl() -> str:
    """The backend MuJoCo will use: $MUJOCO_GL, or EGL when unset and mujoco is not imported yet."""
    if "mujoco" not in sys.modules:
        os.environ.setdefault("MUJOCO_GL", HEADLESS_GL)
    return os.environ.get("MUJOCO_GL", "")


def png_bytes(pixels) -> bytes:
    """An 8-bit RGB PNG of `pixels` (H, W, 3) uint8: the format is small enough to write here."""
    height, width, _ = pixels.shape
    raw = b"".join(b"\x00" + pixels[row].tobytes() for row in range(height))

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + chunk(b"IEND", b"")
    )


def render_png(twin, path, *, width: int = 640, height: int = 480, camera: str = "overview") -> int:
    """Render the twin's present state from `camera` into the PNG at `path`; its size in bytes."""
    import mujoco

    renderer = mujoco.Renderer(twin.model, height, width)
    try:
        renderer.update_scene(twin.data, camera=camera)
        data = png_bytes(renderer.render())
    finally:
        renderer.close()
    with open(path, "wb") as f:
        f.write(data)
    return len(data)
