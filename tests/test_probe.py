"""ShExpProbe: storage, broadcasting, the DFG factor and the closed form of a constant probe."""

import json

import numpy as np
import pytest

from usd_shexp import ShExpProbe
from usd_shexp.model.brdf import dfg_table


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


def test_default_fit_budget_and_the_talks_size():
    from usd_shexp.fitting.fit import TALK, FitSettings

    def size(s):
        n = (s.p_degree + 1) ** 2 + (s.q_degree + 1) ** 2 - 1 + ((s.t_degree + 1) ** 2 if s.t_degree >= 0 else 0)
        return n * 3 * 4

    assert size(TALK) == 396  # the talk's 33 x 3 float32
    assert size(FitSettings()) <= 1024  # issue 10's budget per probe as float32


def _frame(seed, count=40):
    rng = np.random.default_rng(seed)
    n = rng.normal(size=(count, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    v = rng.normal(size=(count, 3))
    v -= 2 * np.minimum(np.sum(v * n, 1), 0)[:, None] * n
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return n, v, rng.uniform(0.25, 1.0, count)


def test_constant_tail_closed_form():
    # PQ = c and T = tau everywhere: E = c (F0 S + (1 - F0) B tau), E0 = c S.
    c, tau = np.array([2.0, 1.0, 0.5]), np.array([1.5, 0.8, 1.0])
    p = np.zeros((25, 3))
    p[0] = np.log(c) * np.sqrt(4 * np.pi)
    t = np.zeros((4, 3))
    t[0] = np.log(tau) * np.sqrt(4 * np.pi)
    probe = ShExpProbe(p=p, q=np.zeros((8, 3)), t=t, t_degree=1, attenuation=(0.25, 0.1, 0.3))
    n, v, alpha = _frame(4)
    a, b = dfg_table().scale_bias(np.sum(n * v, 1), alpha)
    f0 = np.array([1.0, 0.766, 0.336])
    want = c * (f0 * (a + b)[:, None] + (1 - f0) * b[:, None] * tau)
    np.testing.assert_allclose(probe.evaluate(n, v, alpha, f0=f0), want, rtol=1e-6)
    np.testing.assert_allclose(probe.evaluate(n, v, alpha), c * (a + b)[:, None], rtol=1e-6)


def test_band_attenuation_of_p_q_and_t_closed_form():
    # One band-1 coefficient each: log PQ = exp(-2 c_p alpha) Y_1^0(r) p_2 + exp(-2 c_q alpha) Y_1^1(h) q_2,
    # log T = exp(-2 c_t alpha) Y_1^-1(r) t_1, with Y_1^{-1,0,1} = sqrt(3 / 4 pi) (y, z, x).
    cp, cq, ct = 0.25, 0.1, 0.4
    p, q, t = np.zeros((25, 3)), np.zeros((8, 3)), np.zeros((4, 3))
    p[2], q[2], t[1] = 0.7, -0.4, 0.9
    probe = ShExpProbe(p=p, q=q, t=t, t_degree=1, attenuation=(cp, cq, ct))
    n, v, alpha = _frame(5)
    nv = np.sum(n * v, 1)
    r = 2 * nv[:, None] * n - v
    h = (n + r) / np.linalg.norm(n + r, axis=1, keepdims=True)
    k = np.sqrt(3 / (4 * np.pi))
    log_pq = np.exp(-2 * cp * alpha) * k * r[:, 2] * 0.7 + np.exp(-2 * cq * alpha) * k * h[:, 0] * -0.4
    log_t = np.exp(-2 * ct * alpha) * k * r[:, 1] * 0.9
    a, b = dfg_table().scale_bias(nv, alpha)
    f0 = 0.04
    want = np.exp(log_pq) * (f0 * (a + b) + (1 - f0) * b * np.exp(log_t))
    np.testing.assert_allclose(probe.evaluate(n, v, alpha, f0=f0), np.repeat(want[:, None], 3, 1), rtol=1e-6)


def test_p_lobe_closed_form():
    # log PQ = exp(-2 c_p alpha_p) Y_1^0(d) p_2 with d = normalize((1 - s) r + s n), s = kappa sqrt(alpha) (1 - n.v)^e
    # and alpha_p = alpha (1 - beta (1 - n.v)^f), written here from n itself (the probe recovers n from r and h_r).
    cp, kappa, e, beta, f = 0.3, 0.625, 1.5, 0.375, 2.0  # float16 numbers, as a probe stores them
    p, q = np.zeros((25, 3)), np.zeros((8, 3))
    p[2] = 0.8
    n, v, alpha = _frame(7)
    nv = np.sum(n * v, 1)
    r = 2 * nv[:, None] * n - v
    s = kappa * np.sqrt(alpha) * (1 - nv) ** e
    d = (1 - s)[:, None] * r + s[:, None] * n
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    alpha_p = alpha * (1 - beta * (1 - nv) ** f)
    k = np.sqrt(3 / (4 * np.pi))
    a, b = dfg_table().scale_bias(nv, alpha)
    lobed = ShExpProbe(p=p, q=q, attenuation=(cp, 0.5, 0.5), p_lobe=(kappa, e, beta, f))
    want = np.exp(np.exp(-2 * cp * alpha_p) * k * d[:, 2] * 0.8) * (a + b)
    np.testing.assert_allclose(lobed.evaluate(n, v, alpha), np.repeat(want[:, None], 3, 1), rtol=1e-6)
    assert np.max(s) > 0.2 and np.min(alpha_p / alpha) < 0.75  # the samples do lean and sharpen
    plain = ShExpProbe(p=p, q=q, attenuation=(cp, 0.5, 0.5))
    want_r = np.exp(np.exp(-2 * cp * alpha) * k * r[:, 2] * 0.8) * (a + b)
    np.testing.assert_allclose(plain.evaluate(n, v, alpha)[:, 0], want_r, rtol=1e-6)
    # kappa = 1, e = 0 at alpha = 1: P at the normal whatever the view
    full = ShExpProbe(p=p, q=q, attenuation=(cp, 0.5, 0.5), p_lobe=(1.0, 0.0, 0.0, 1.0))
    a1, b1 = dfg_table().scale_bias(nv, np.ones_like(nv))
    want_n = np.exp(np.exp(-2 * cp) * k * n[:, 2] * 0.8) * (a1 + b1)
    np.testing.assert_allclose(full.evaluate(n, v, 1.0)[:, 0], want_n, rtol=1e-6)
    back = ShExpProbe.from_json(lobed.to_json())
    assert back.bit_equal(lobed) and back.p_lobe == (kappa, e, beta, f) and not back.bit_equal(plain)
    assert ShExpProbe(p=p, q=q, p_lobe=(0.3, 2, 0.3, 2)).p_lobe == (float(np.float16(0.3)), 2.0, float(np.float16(0.3)), 2.0)
    for bad in ((1.5, 1, 0, 1), (-0.1, 1, 0, 1), (0.5, -1, 0, 1), (0.5, 1, 1.0, 1), (0.5, 1, 0, 17), (0.5, 1)):
        with pytest.raises(ValueError, match="p_lobe"):
            ShExpProbe(p=p, q=q, p_lobe=bad)


def test_tail_and_attenuation_round_trip_and_validation():
    probe = random_probe(4, 5, 3)
    probe.t_degree, probe.t, probe.attenuation = 1, np.arange(12.0).reshape(4, 3) * 0.1, (0.25, 0.1, 0.0)
    probe = ShExpProbe.from_dict(probe.to_dict())
    back = ShExpProbe.from_json(probe.to_json())
    assert back.bit_equal(probe) and back.t_degree == 1
    assert back.attenuation == (0.25, float(np.float32(0.1)), 0.0)  # float32, as USD stores it
    assert back.coefficient_count == 36 + 15 + 4 and back.nbytes("float32") == 660
    talk = ShExpProbe.from_dict({k: v for k, v in random_probe().to_dict().items() if k not in ("t", "t_degree", "attenuation")})
    assert talk.t_degree == -1 and talk.t.shape == (0, 3) and talk.attenuation == (0.5, 0.5, 0.5)
    with pytest.raises(ValueError, match=r"t must have shape \(4, 3\) for t_degree 1"):
        ShExpProbe(p=np.zeros((25, 3)), q=np.zeros((8, 3)), t=np.zeros((3, 3)), t_degree=1)
    with pytest.raises(ValueError, match="attenuation"):
        ShExpProbe(p=np.zeros((25, 3)), q=np.zeros((8, 3)), attenuation=(0.5, -0.1, 0.5))


def test_float16_copy_rounds_every_block():
    probe = random_probe(6)
    probe = ShExpProbe(probe.p, probe.q, t=np.full((1, 3), 0.1), t_degree=0)
    half = probe.astype(np.float16)
    for name in ("p", "q", "t"):
        np.testing.assert_array_equal(getattr(half, name), getattr(probe, name).astype(np.float16).astype(np.float32))
    assert half.t_degree == 0 and half.attenuation == probe.attenuation
