"""ShExpProbe: storage, broadcasting, the DFG factor and the closed form of a constant probe."""

import json

import numpy as np
import pytest

from usd_shexp import ShExpProbe
from usd_shexp.brdf import dfg_table


def random_probe(seed=0, p_degree=4, q_degree=2):
    rng = np.random.default_rng(seed)
    return ShExpProbe(
        p=rng.normal(size=((p_degree + 1) ** 2, 3)) * 0.3,
        q=rng.normal(size=((q_degree + 1) ** 2 - 1, 3)) * 0.3,
        p_degree=p_degree,
        q_degree=q_degree,
        samples=2048,
        seed=7,
        fit_error=0.0123,
    )


def test_json_round_trip_is_bit_identical():
    probe = random_probe()
    back = ShExpProbe.from_json(json.dumps(json.loads(probe.to_json())))
    assert back.bit_equal(probe)
    assert back.samples == 2048 and back.seed == 7 and back.fit_error == pytest.approx(0.0123)


def test_nbytes_is_99_numbers():
    probe = random_probe()
    assert probe.coefficient_count == 33
    assert probe.nbytes("float32") == 396 and probe.nbytes("float16") == 198


def test_shapes_and_range_are_validated():
    with pytest.raises(ValueError, match=r"p must have shape \(25, 3\)"):
        ShExpProbe(p=np.zeros((24, 3)), q=np.zeros((8, 3)))
    with pytest.raises(ValueError, match=r"q must have shape \(8, 3\)"):
        ShExpProbe(p=np.zeros((25, 3)), q=np.zeros((9, 3)))
    with pytest.raises(ValueError, match="alpha_range"):
        ShExpProbe(p=np.zeros((25, 3)), q=np.zeros((8, 3)), alpha_range=(0.5, 0.4))


def test_constant_probe_closed_form():
    # p_0 = log(c) sqrt(4 pi), all else 0: PQ = c, so E0 = c S and E = c (F0 A + B).
    c = np.array([2.0, 1.0, 0.5])
    p = np.zeros((25, 3))
    p[0] = np.log(c) * np.sqrt(4 * np.pi)
    probe = ShExpProbe(p=p, q=np.zeros((8, 3)))
    rng = np.random.default_rng(1)
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    v = rng.normal(size=(50, 3))
    v -= 2 * np.minimum(np.sum(v * n, 1), 0)[:, None] * n
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    alpha = rng.uniform(0.25, 1.0, 50)
    mu = np.sum(n * v, 1)
    a, b = dfg_table().scale_bias(mu, alpha)
    np.testing.assert_allclose(probe.evaluate(n, v, alpha), c * (a + b)[:, None], rtol=1e-6)
    f0 = np.array([1.0, 0.766, 0.336])
    np.testing.assert_allclose(probe.evaluate(n, v, alpha, f0=f0), c * (f0 * a[:, None] + b[:, None]), rtol=1e-6)


def test_broadcasting_of_alpha_and_f0():
    probe = random_probe(2)
    n = np.tile([[0.0, 0.0, 1.0]], (4, 1))
    v = np.array([[0, 0, 1], [0.6, 0, 0.8], [0, 0.6, 0.8], [0.8, 0, 0.6]], dtype=float)
    scalar = probe.evaluate(n, v, 0.5, f0=0.04)
    assert scalar.shape == (4, 3)
    np.testing.assert_allclose(probe.evaluate(n, v, np.full(4, 0.5), f0=np.full((4, 3), 0.04)), scalar)
    np.testing.assert_allclose(probe.evaluate(n, v, 0.5, f0=[0.04, 0.04, 0.04]), scalar)
    np.testing.assert_allclose(probe.evaluate(n[:1], v[:1], 0.5, f0=0.04), scalar[:1])


def test_alpha_outside_range_is_clamped_with_a_warning():
    probe = random_probe(3)
    n = np.array([[0.0, 0.0, 1.0]])
    with pytest.warns(UserWarning, match="clamped"):
        low = probe.evaluate(n, n, 0.05)
    np.testing.assert_array_equal(low, probe.evaluate(n, n, 0.25))
