"""The compiled split-sum prefilter against the numpy one it replaces in :class:`SplitSum`."""

import numpy as np
import pytest

from usd_shexp.envmap.environment import Environment
from usd_shexp.baselines.prefilter_kernel import prefilter_level
from usd_shexp.baselines.splitsum import SplitSum
from usd_shexp.baselines.splitsum import prefilter_level as numpy_level


@pytest.mark.parametrize("face, alpha", [(8, 0.25), (4, 0.5), (1, 1.0)])
def test_matches_the_numpy_prefilter(face, alpha):
    rng = np.random.default_rng(face)
    src = Environment.from_cube(rng.gamma(0.5, 2.0, (6, 16, 16, 3)))
    fast = prefilter_level(src, face, alpha, 256)
    np.testing.assert_allclose(fast, numpy_level(src, face, alpha, 256), rtol=1e-6, atol=0)


def test_a_constant_source_prefilters_to_the_constant():
    levels = SplitSum.from_environment(Environment.constant((1.0, 2.0, 3.0), 16), face_size=16, samples=64).levels
    for level in levels[1:]:
        np.testing.assert_allclose(level, np.broadcast_to([1.0, 2.0, 3.0], level.shape), rtol=1e-6)
