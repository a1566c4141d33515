"""usd_shexp.model.sampling: Hammersley points and tangent frames, against closed forms."""

import numpy as np

from usd_shexp.model.sampling import hammersley, radical_inverse_2, tangent_frames


def test_radical_inverse_mirrors_the_bits():
    i = np.array([0, 1, 2, 3, 5, 12345, 2**31 + 7, 2**32 - 1])
    # independent: the 32-bit binary string of i, reversed, read as a binary fraction
    expected = [int(format(int(k), "032b")[::-1], 2) / 2.0**32 for k in i]
    np.testing.assert_array_equal(radical_inverse_2(i), expected)


def test_hammersley_points_plain_and_centred():
    np.testing.assert_array_equal(hammersley(4), [[0, 0], [0.25, 0.5], [0.5, 0.25], [0.75, 0.75]])
    np.testing.assert_array_equal(hammersley(4, centred=True)[:, 0], [0.125, 0.375, 0.625, 0.875])
    # a (0, 1)-sequence in base 2: each of the 2^k dyadic strips of the second coordinate holds n / 2^k points
    u = hammersley(256)[:, 1]
    for k in range(1, 9):
        assert np.all(np.bincount((u * 2**k).astype(int), minlength=2**k) == 256 // 2**k)


def test_tangent_frames_are_orthonormal_and_right_handed():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(500, 3))
    n = np.concatenate([n / np.linalg.norm(n, axis=1, keepdims=True), np.eye(3), -np.eye(3)])
    t1, t2 = tangent_frames(n)
    for a, b in ((t1, t2), (t1, n), (t2, n)):
        np.testing.assert_allclose(np.sum(a * b, axis=1), 0.0, atol=1e-15)
    for a in (t1, t2):
        np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(np.cross(t1, t2), n, atol=1e-15)
