"""The per-capture work of a preview: exact reference terms and the split-sum chain, cached.

What :func:`usd_shexp.qa.preview.render_probe` needs from a probe's capture
depends only on the capture's pixels and the settings (the sphere view and
its resolution, the alphas, the split-sum face and sample count), so it is
kept in an :class:`usd_shexp.envmap.capture_cache.ArrayCache` under two keys per
capture content:

* ``reference``: ``e0, e1`` ``(A, N, 3)``, :func:`usd_shexp.qa.protocol.reference_terms`
  over the view's ``N`` sphere pixels;
* ``splitsum``: ``level<k>`` the prefiltered levels built so far
  (:meth:`usd_shexp.baselines.splitsum.SplitSum.built_levels`).

:func:`precompute` fills a cache for many captures at once, distinct by
content and skipping what is cached: the reference terms of all of them in
one batch (the quadrature weights depend on the sphere samples, the alphas
and the 256 x 128 reference grid, not on the capture, so they are computed
once), then the split-sum levels; rendering then finds every entry.  Cached
and fresh values are bit-identical, and a capture's values do not depend on
the other captures of the batch.  This module imports no ``pxr``.
"""

from __future__ import annotations

import numpy as np

from usd_shexp.envmap import capture_cache
from usd_shexp.qa import protocol as qa
from usd_shexp import task_pool
from usd_shexp.baselines.reference import reflectance_terms_batch
from usd_shexp.baselines.splitsum import SplitSum, capture_face

#: Captures per reference batch (bounds the memory: about 2 MB a capture at 256 x 128 and 64 px spheres).
BATCH = 32


def reference_key(cache, content: str, views, view: str, alphas) -> str:
    return cache.key("reference", content, resolution=views.resolution, view=view, alphas=[float(a) for a in alphas])


def splitsum_key(cache, content: str, face: int, samples: int) -> str:
    return cache.key("splitsum", content, face=int(face), samples=int(samples))


def reference_terms(env, views, view, alphas, cache=None, content=None):
    """:func:`usd_shexp.qa.protocol.reference_terms` over ``views``, through ``cache`` when given."""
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
    """The split-sum baseline of ``env`` (face None: :func:`usd_shexp.baselines.splitsum.capture_face`) with the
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


def _reference_batch(envs, views, alphas) -> list:
    """:func:`usd_shexp.qa.protocol.reference_terms` of each capture of ``envs``, computed together
    (:func:`usd_shexp.baselines.reference.reflectance_terms_batch`: the quadrature weights once for all
    captures, each capture's values those of :func:`usd_shexp.qa.protocol.reference_terms`)."""
    refs = [qa.reference_environment(env) for env in envs]
    return reflectance_terms_batch(refs, views.n, views.v, alphas)


def precompute(envs, cache, views, view, alphas, *, with_splitsum=True, face=None, samples=1024, jobs=None,
               progress=False) -> int:
    """Fill ``cache`` with the entries of the captures ``envs`` that it lacks; returns how many were computed.

    Captures are distinct by content.  The reference terms of every capture
    that lacks them are computed in one batch (:func:`_reference_batch`), the
    split-sum levels capture by capture; all in this process, the compiled
    kernels on numba's threads (at most ``jobs``, None: all).  A capture whose
    work fails is left out (rendering it reports the error).
    """
    import numba
    from tqdm import tqdm

    todo = {}  # content -> (env, needs reference, needs split-sum)
    for env in envs:
        content = capture_cache.content_hash(env)
        if content in todo:
            continue
        need_ref = cache.load(reference_key(cache, content, views, view, alphas)) is None
        need_ss = with_splitsum and cache.load(splitsum_key(cache, content, face or capture_face(env), samples)) is None
        if need_ref or need_ss:
            todo[content] = (env, need_ref, need_ss)
    threads = numba.get_num_threads()
    if jobs is not None:
        numba.set_num_threads(max(1, min(int(jobs), numba.config.NUMBA_NUM_THREADS)))
    failed = set()
    bar = tqdm(total=len(todo), desc="captures", unit="capture", disable=not (progress and todo), leave=False)
    try:
        refs = [(content, env) for content, (env, need_ref, _) in todo.items() if need_ref]
        for start in range(0, len(refs), BATCH):
            part = refs[start : start + BATCH]
            try:
                batch = _reference_batch([env for _, env in part], views, alphas)
            except task_pool.TASK_ERRORS:
                failed.update(content for content, _ in part)
                continue
            for (content, _), terms in zip(part, batch):
                cache.store(reference_key(cache, content, views, view, alphas),
                            {"e0": np.stack([t[0] for t in terms]), "e1": np.stack([t[1] for t in terms])})
        for content, (env, _, need_ss) in todo.items():
            if need_ss and content not in failed:
                try:
                    splitsum(env, face, samples, alphas, cache, content)
                except task_pool.TASK_ERRORS:
                    failed.add(content)
            bar.update()
    finally:
        bar.close()
        numba.set_num_threads(threads)
    return len(todo) - len(failed)


__all__ = ["reference_terms", "splitsum", "precompute", "reference_key", "splitsum_key"]
