"""Split-sum cube chains prefiltered from the probes' own captures, laid out as GL cube faces (pxr-free).

Each record's capture is prefiltered by :class:`usd_shexp.baselines.splitsum.SplitSum`
(face :data:`FACE` = 128 and 1024 GGX samples a texel, as engines ship; the
levels the frame's alphas read, from the capture with its texels
replicated up to face 128 (:func:`chain_source`), through the on-disk cache of
:mod:`usd_shexp.envmap.capture_cache`, so a second render of the same
captures prefilters nothing).  Levels that no lookup of the frame reads are
left zero.  The chain's faces follow OpenEXR's ``envmap=cube``; a GL cube
map has its own face orientation (the OpenGL spec's cube-map table:
``+X: (s, t) -> (1, -t, -s)``, ``-X: (-1, -t, s)``, ``+Y: (s, 1, t)``,
``-Y: (s, -1, -t)``, ``+Z: (s, -t, 1)``, ``-Z: (-s, -t, -1)``, ``s, t`` in
``[-1, 1]`` along columns and rows), so every level is re-indexed
(:func:`gl_face_order`: a permutation of texels, no resampling) and a GL
lookup along ``d`` reads the chain's texel along ``d``.
"""

from __future__ import annotations

import time
from functools import lru_cache

import numpy as np

from usd_shexp.envmap import capture_cache, cubemap
from usd_shexp.envmap.environment import CUBE, Environment
from usd_shexp.qa.preview_captures import splitsum

#: Face of the prefiltered chains and GGX samples a texel (docs/method.md's split-sum, as engines ship it).
FACE, SAMPLES = 128, 1024


def _gl_directions(face: int, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    one = np.ones_like(s)
    return np.stack([(one, -t, -s), (-one, -t, s), (s, one, t), (s, -one, -t), (s, -t, one), (-s, -t, -one)][face],
                    axis=-1)


@lru_cache(maxsize=16)
def gl_face_order(size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(face, row, col)`` each ``(6, size, size)``: the OpenEXR texel that GL's texel ``[f, row, col]`` shows."""
    c = (np.arange(size) + 0.5) * (2.0 / size) - 1.0
    s, t = np.meshgrid(c, c, indexing="xy")
    dirs = np.stack([_gl_directions(f, s, t) for f in range(6)])
    face, es, et = cubemap.direction_to_face(dirs.reshape(-1, 3))
    col = np.clip(np.floor((es + 1.0) * 0.5 * size), 0, size - 1).astype(np.int64)
    row = np.clip(np.floor((et + 1.0) * 0.5 * size), 0, size - 1).astype(np.int64)
    shape = (6, size, size)
    return face.reshape(shape), row.reshape(shape), col.reshape(shape)


def to_gl_faces(level: np.ndarray) -> np.ndarray:
    """One level ``(6, F, F, C)`` in OpenEXR's face layout -> GL's."""
    face, row, col = gl_face_order(level.shape[1])
    return level[face, row, col]


def chain_source(env, face: int):
    """The capture as the chain's level 0: a cube capture whose face divides ``face`` with each texel
    replicated (the same piecewise-constant radiance on ``face`` texels, no new blur); else ``env`` itself
    (:class:`~usd_shexp.baselines.splitsum.SplitSum` resamples it)."""
    if env.layout != CUBE or face % env.data.shape[1]:
        return env
    k = face // env.data.shape[1]
    data = np.repeat(np.repeat(env.data, k, axis=1), k, axis=2) if k > 1 else env.data
    return Environment(data, CUBE, env.source)


def prefiltered_chains(captures, alphas, face: int = FACE, samples: int = SAMPLES, cache_dir=None):
    """``(levels, count, seconds)``: ``levels[k]`` ``(K, 6, F_k, F_k, 3)`` float32 in GL face order for the
    captures (``Environment`` per record, K of them), ``count`` = levels of the chain (log2 F + 1), the
    prefiltering's wall seconds.  ``alphas``: the GGX alphas the frame's lookups use."""
    start = time.perf_counter()
    cache = capture_cache.ArrayCache(capture_cache.default_dir() if cache_dir is None else cache_dir)
    chains = []
    for env in captures:
        source = chain_source(env, face)
        chains.append(splitsum(source, face, samples, list(alphas), cache, capture_cache.content_hash(source)))
    count = chains[0].level_count
    levels = []
    for k in range(count):
        size = face >> k
        stack = np.zeros((len(chains), 6, size, size, 3), np.float32)
        for i, chain in enumerate(chains):
            built = chain.built_levels().get(k)
            if built is not None:
                stack[i] = to_gl_faces(built)
        levels.append(stack)
    return levels, count, time.perf_counter() - start


__all__ = ["FACE", "SAMPLES", "gl_face_order", "to_gl_faces", "prefiltered_chains"]
