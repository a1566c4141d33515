"""Embree ray queries: the packet path (usd_shexp.capture.embree_packets) against closed forms and embreex's own ``run``."""

import numpy as np
import pytest
import trimesh

from usd_shexp.capture import embree_packets
from usd_shexp.capture.tracer import Tracer, fibonacci_sphere

pytestmark = pytest.mark.skipif(embree_packets.load() is None, reason="embreex's wheel bundles no libembree4 here")


def _scene(seed=0):
    """Icospheres and boxes: curved faces, shared edges, and creases (ties between two faces)."""
    rng = np.random.default_rng(seed)
    parts = [trimesh.creation.icosphere(subdivisions=2, radius=rng.uniform(0.3, 0.8)).apply_translation(rng.uniform(-3, 3, 3))
             for _ in range(5)]
    parts += [trimesh.creation.box(rng.uniform(0.5, 1.5, 3)).apply_translation(rng.uniform(-3, 3, 3)) for _ in range(5)]
    mesh = trimesh.util.concatenate(parts)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def test_hits_of_a_quad_match_the_closed_form():
    """Rays from the origin to the plane z = 1 (a quad of two triangles): t = 1 / d_z, and the
    barycentrics rebuild the hit point; rays that miss the quad escape.  13 rays: a partial packet."""
    v = np.array([[-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    tracer = Tracer(v, f)
    assert tracer.packets is not None and tracer.scene is None
    rng = np.random.default_rng(1)
    target = np.column_stack([rng.uniform(-1.6, 1.6, 13), rng.uniform(-1.6, 1.6, 13), np.ones(13)])
    dirs = target / np.linalg.norm(target, axis=1, keepdims=True)
    for origins in (np.zeros(3), np.zeros((13, 3))):  # coherent (one origin) and incoherent
        prim, t, u, w = tracer.intersect(origins, dirs)
        inside = (np.abs(target[:, :2]) < 1).all(1)
        assert np.array_equal(prim >= 0, inside) and inside.sum() >= 3 and (~inside).sum() >= 3
        np.testing.assert_allclose(t[inside], 1 / dirs[inside, 2], rtol=1e-6)
        assert np.isinf(t[~inside]).all()
        corners = v[f[prim[inside]]]
        point = (1 - u[inside] - w[inside])[:, None] * corners[:, 0] + u[inside][:, None] * corners[:, 1] \
            + w[inside][:, None] * corners[:, 2]
        np.testing.assert_allclose(point, target[inside], atol=1e-5)


def test_visible_matches_the_closed_form_distance():
    v = np.array([[-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)
    tracer = Tracer(v, np.array([[0, 1, 2], [0, 2, 3]]))
    up = np.array([[0.0, 0.0, 1.0]] * 3 + [[0.0, 0.0, -1.0]])
    assert tracer.visible(np.zeros((1, 3)), up, np.array([0.5, 0.999, 1.001, 5.0])).tolist() == [True, True, False, True]
    assert tracer.visible(np.zeros((4, 3)), up).tolist() == [False, False, False, True]


def test_incoherent_packets_give_embreex_hits_bit_for_bit():
    v, f = _scene()
    rng = np.random.default_rng(2)
    origins = rng.uniform(-4, 4, (20_001, 3))
    dirs = fibonacci_sphere(20_001)[rng.permutation(20_001)]
    got, ref = Tracer(v, f).first_hits(origins, dirs), Tracer(v, f, packets=False).first_hits(origins, dirs)
    hit = ref[0] >= 0
    assert 0.1 < hit.mean() < 0.9
    assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
    assert np.array_equal(got[2][hit], ref[2][hit]) and np.array_equal(got[3][hit], ref[3][hit])
    assert (got[2][~hit] == 0).all() and (got[3][~hit] == 0).all()


def test_coherent_packets_differ_from_embreex_only_on_ties():
    """Rays from one point: the same distances everywhere; a different triangle only where two are
    hit at exactly the same distance (box edges), never a miss for a hit."""
    v, f = _scene()
    tracer, ref = Tracer(v, f), Tracer(v, f, packets=False)
    dirs = fibonacci_sphere(50_000)
    for origin in (np.zeros(3), np.array([2.5, -1.0, 0.5])):
        got, want = tracer.first_hits(origin, dirs), ref.first_hits(origin, dirs)
        assert np.array_equal(got[1], want[1])
        assert (got[0] != want[0]).mean() < 1e-3
        same = got[0] == want[0]
        assert np.array_equal(got[2][same], want[2][same])


def test_occlusion_matches_embreex_with_and_without_limits():
    v, f = _scene(3)
    tracer, ref = Tracer(v, f), Tracer(v, f, packets=False)
    rng = np.random.default_rng(4)
    origins = rng.uniform(-4, 4, (5000, 3))
    dirs = fibonacci_sphere(5000)
    tmax = rng.uniform(0.1, 6.0, 5000)
    for o in (origins, origins[:1]):
        assert np.array_equal(tracer.visible(o, dirs), ref.visible(np.broadcast_to(o, dirs.shape), dirs))
        vis = tracer.visible(o, dirs, tmax)
        assert np.array_equal(vis, ref.visible(np.broadcast_to(o, dirs.shape), dirs, tmax))
        assert (~vis).sum() >= 50 and vis.sum() >= 50  # both answers occur


def test_empty_scenes_and_bad_origins():
    empty = Tracer(np.zeros((0, 3)), np.zeros((0, 3), int))
    prim, t, _, _ = empty.first_hits(np.zeros(3), fibonacci_sphere(5))
    assert (prim == -1).all() and np.isinf(t).all() and empty.visible(np.zeros(3), fibonacci_sphere(5)).all()
    v, f = _scene()
    with pytest.raises(ValueError, match=r"origins must be \(3,\) or \(4, 3\)"):
        Tracer(v, f).first_hits(np.zeros((2, 3)), fibonacci_sphere(4))
    assert Tracer(v, f).first_hits(np.zeros(3), np.zeros((0, 3)))[0].shape == (0,)


def test_hits_do_not_depend_on_the_bvh_build_threads():
    """Coherent traversal picks between tied triangles by the BVH: the BVH must not depend on Embree's
    build threads (a bake's workers build their own), so neither do the captures."""
    v, f = _scene(5)
    api = embree_packets.load()
    dirs = fibonacci_sphere(30_000)
    one = embree_packets.PacketScene(api, v, f, config="threads=1")
    many = embree_packets.PacketScene(api, v, f, config="threads=4")
    for origin in (np.zeros(3), np.array([1.5, 0.5, -2.0])):
        a, b = one.first_hits(origin, dirs), many.first_hits(origin, dirs)
        assert all(np.array_equal(x, y) for x, y in zip(a, b))
    with pytest.raises(RuntimeError, match="Embree"):
        embree_packets.PacketScene(api, v, f, config="threads=-")
