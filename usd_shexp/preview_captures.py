"""The per-capture work of a preview: exact reference terms and the split-sum chain, cached.

What :func:`usd_shexp.preview.render_probe` needs from a probe's capture
depends only on the capture's pixels and the settings (the sphere view and
its resolution, the alphas, the split-sum face and sample count), so it is
kept in an :class:`usd_shexp.capture_cache.ArrayCache` under two keys per
capture content:

* ``reference``: ``e0, e1`` ``(A, N, 3)``, :func:`usd_shexp.qa.reference_terms`
  over the view's ``N`` sphere pixels;
* ``splitsum``: ``level<k>`` the prefiltered levels built so far
  (:meth:`usd_shexp.splitsum.SplitSum.built_levels`).

:func:`precompute` fills a cache for many captures at once, distinct by
content and skipping what is cached, in a ``spawn`` process pool when there
are enough of them (:func:`usd_shexp.task_pool.pool_size`); rendering then
finds every entry.  Cached and fresh values are bit-identical.  This module
imports no ``pxr``.
"""

from __future__ import annotations

import numpy as np

from . import capture_cache, qa, task_pool
from .splitsum import SplitSum, capture_face


def reference_key(cache, content: str, views, view: str, alphas) -> str:
    return cache.key("reference", content, resolution=views.resolution, view=view, alphas=[float(a) for a in alphas])


def splitsum_key(cache, content: str, face: int, samples: int) -> str:
    return cache.key("splitsum", content, face=int(face), samples=int(samples))


def reference_terms(env, views, view, alphas, cache=None, content=None):
    """:func:`usd_shexp.qa.reference_terms` over ``views``, through ``cache`` when given."""
    if cache is None:
        return qa.reference_terms(env, views, alphas)
    key = reference_key(cache, content, views, view, alphas)
    hit = cache.load(key)
    if hit is None:
        terms = qa.reference_terms(env, views, alphas)
        cache.store(key, {"e0": np.stack([t[0] for t in terms]), "e1": np.stack([t[1] for t in terms])})
        return terms
    return list(zip(hit["e0"], hit["e1"]))


def splitsum(env, face, samples, alphas, cache=None, content=None) -> SplitSum:
    """The split-sum baseline of ``env`` (face None: :func:`usd_shexp.splitsum.capture_face`) with the
    levels ``alphas`` read built, through ``cache`` when given."""
    face = int(face or capture_face(env))
    if cache is None:
        return SplitSum.from_environment(env, face_size=face, samples=samples, alphas=alphas)
    key = splitsum_key(cache, content, face, samples)
    cached = {int(k[len("level"):]): v for k, v in (cache.load(key) or {}).items()}
    chain = SplitSum.from_environment(env, face_size=face, samples=samples, alphas=alphas, levels=cached)
    built = chain.built_levels()
    if set(built) != set(cached):
        cache.store(key, {f"level{k}": v for k, v in built.items()})
    return chain


def _keys(cache, env, views, view, alphas, with_splitsum, face, samples) -> list[str]:
    content = capture_cache.content_hash(env)
    keys = [reference_key(cache, content, views, view, alphas)]
    if with_splitsum:
        keys.append(splitsum_key(cache, content, face or capture_face(env), samples))
    return keys


def capture_arrays(env, views, view, alphas, with_splitsum, face, samples) -> dict:
    """``{key: {name: array}}``: the entries a preview of ``env`` caches (what a pool worker returns)."""
    cache = capture_cache.ArrayCache(None)
    content = capture_cache.content_hash(env)
    reference_terms(env, views, view, alphas, cache, content)
    if with_splitsum:
        splitsum(env, face, samples, alphas, cache, content)
    return {k: cache.load(k) for k in _keys(cache, env, views, view, alphas, with_splitsum, face, samples)}


def precompute(envs, cache, views, view, alphas, *, with_splitsum=True, face=None, samples=1024, jobs=1,
               progress=False) -> int:
    """Fill ``cache`` with the entries of the captures ``envs`` that it lacks; returns how many were computed.

    Captures are distinct by content; the work runs in
    :func:`usd_shexp.task_pool.pool_size` processes.  A capture whose work
    fails is left out (rendering it reports the error).
    """
    todo = {}
    for env in envs:
        keys = _keys(cache, env, views, view, alphas, with_splitsum, face, samples)
        if any(cache.load(k) is None for k in keys):
            todo.setdefault(keys[0], env)
    tasks = [(capture_arrays, (env, views, view, tuple(alphas), with_splitsum, face, samples)) for env in todo.values()]
    done = 0
    for result in task_pool.run_tasks(tasks, task_pool.pool_size(len(tasks), jobs), progress, desc="captures"):
        if isinstance(result, dict):
            for key, arrays in result.items():
                cache.store(key, arrays)
            done += 1
    return done


__all__ = ["reference_terms", "splitsum", "capture_arrays", "precompute", "reference_key", "splitsum_key"]
