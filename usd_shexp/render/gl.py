"""The headless OpenGL side: an EGL context through moderngl, cube-map arrays, timed passes.

moderngl is this command's run-time dependency (the ``render`` extra); a
missing moderngl or a failing EGL context is :class:`GLUnavailable`, one
line.  moderngl has no cube-map-array texture, so :class:`CubeArray` makes
one with the context's own GL entry points (``libOpenGL``, through ctypes):
``GL_TEXTURE_CUBE_MAP_ARRAY``, immutable storage, seamless trilinear
filtering, layer ``6 k + face`` of probe ``k``, faces in GL's order and
orientation (+X, -X, +Y, -Y, +Z, -Z).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import time

import numpy as np

GL_TEXTURE_CUBE_MAP_ARRAY = 0x9009
GL_TEXTURE_CUBE_MAP_SEAMLESS = 0x884F
GL_RGBA16F, GL_RGBA, GL_HALF_FLOAT = 0x881A, 0x1908, 0x140B
GL_TEXTURE_MIN_FILTER, GL_TEXTURE_MAG_FILTER = 0x2801, 0x2800
GL_LINEAR, GL_LINEAR_MIPMAP_LINEAR = 0x2601, 0x2703
GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE = 0x2802, 0x2803, 0x812F
GL_TEXTURE0 = 0x84C0


class GLUnavailable(RuntimeError):
    """No moderngl or no headless OpenGL 4.3 context; the message is one line saying which and what to install."""


def create_context():
    """A standalone moderngl context on headless EGL, OpenGL 4.3 (llvmpipe here, any GL 4.3 GPU elsewhere)."""
    try:
        import moderngl
    except ImportError:
        raise GLUnavailable("moderngl is not installed: install the render extra (pip install 'usd-shexp[render]')") from None
    try:
        return moderngl.create_standalone_context(backend="egl", require=430)
    except Exception as exc:  # noqa: BLE001 - moderngl/glcontext raise plain Exceptions
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise GLUnavailable(f"no headless EGL OpenGL 4.3 context ({text}); install Mesa's EGL and "
                            "llvmpipe (apt: libegl1 libgl1-mesa-dri) or run on a machine with a GL 4.3 GPU") from None


def _gl_library():
    for name in ("OpenGL", "GL"):
        found = ctypes.util.find_library(name)
        if found:
            return ctypes.CDLL(found)
    raise GLUnavailable("cannot find libOpenGL or libGL for the cube-map-array texture")


class CubeArray:
    """A ``GL_TEXTURE_CUBE_MAP_ARRAY`` of RGBA16F cube chains (what engines ship for split-sum).

    ``levels[k]``: ``(L, 6, F_k, F_k, 3)`` float32 (``F_k = F >> k``), L cubes,
    faces in GL order and orientation (:mod:`usd_shexp.render.cube_chains`);
    stored as half floats (rounded to nearest).  :meth:`bind` binds it to a
    texture unit before a draw (moderngl does not know the texture).
    """

    def __init__(self, levels: list[np.ndarray]):
        self._gl = gl = _gl_library()
        while gl.glGetError():  # errors left by earlier calls are not this texture's
            pass
        count, _, face = levels[0].shape[:3]
        self.name = ctypes.c_uint(0)
        gl.glGenTextures(1, ctypes.byref(self.name))
        gl.glActiveTexture(GL_TEXTURE0)
        gl.glBindTexture(GL_TEXTURE_CUBE_MAP_ARRAY, self.name)
        gl.glTexStorage3D(GL_TEXTURE_CUBE_MAP_ARRAY, len(levels), GL_RGBA16F, face, face, 6 * count)
        for k, level in enumerate(levels):
            size = level.shape[2]
            rgba = np.ones(level.shape[:4] + (4,), np.float16)
            rgba[..., :3] = level
            rgba = np.ascontiguousarray(rgba)
            gl.glTexSubImage3D(GL_TEXTURE_CUBE_MAP_ARRAY, k, 0, 0, 0, size, size, 6 * count, GL_RGBA, GL_HALF_FLOAT,
                               rgba.ctypes.data_as(ctypes.c_void_p))
        for pname, value in ((GL_TEXTURE_MIN_FILTER, GL_LINEAR_MIPMAP_LINEAR), (GL_TEXTURE_MAG_FILTER, GL_LINEAR),
                             (GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE), (GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE)):
            gl.glTexParameteri(GL_TEXTURE_CUBE_MAP_ARRAY, pname, value)
        gl.glEnable(GL_TEXTURE_CUBE_MAP_SEAMLESS)
        error = gl.glGetError()
        if error:
            raise GLUnavailable(f"the GL context refused a {count}-cube RGBA16F cube-map array of face {face} "
                                f"(GL error 0x{error:04x})")

    def bind(self, unit: int) -> None:
        self._gl.glActiveTexture(GL_TEXTURE0 + unit)
        self._gl.glBindTexture(GL_TEXTURE_CUBE_MAP_ARRAY, self.name)

    def release(self) -> None:
        self._gl.glDeleteTextures(1, ctypes.byref(self.name))


def timed(ctx, draw, repeats: int = 1) -> list[float]:
    """Wall seconds of ``draw()`` each of ``repeats`` times, the pipeline drained before and after (``ctx.finish``),
    after one untimed draw of a single pixel (llvmpipe compiles a program at its first draw)."""
    ctx.scissor = (0, 0, 1, 1)
    draw()
    ctx.finish()
    ctx.scissor = None
    out = []
    for _ in range(max(1, int(repeats))):
        ctx.finish()
        start = time.perf_counter()
        draw()
        ctx.finish()
        out.append(time.perf_counter() - start)
    return out


__all__ = ["GLUnavailable", "create_context", "CubeArray", "timed"]
