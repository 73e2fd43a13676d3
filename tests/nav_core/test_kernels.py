import math

import numpy as np

from nav_core.kernels import py_hypot


def test_py_hypot_is_pythons_hypot_bit_for_bit():
    rng = np.random.default_rng(3)
    for scale in (1e-300, 1e-6, 0.05, 1.0, 1e300):  # normal numbers (see _hypot)
        a = rng.normal(0, scale, 4000)
        b = rng.normal(0, scale, 4000) * rng.choice([1.0, 1e-4, 1e-12, 0.0], 4000)
        assert all(py_hypot(x, y) == math.hypot(x, y) for x, y in zip(a.tolist(), b.tolist()))
    assert py_hypot(math.inf, math.nan) == math.inf and math.isnan(py_hypot(math.nan, 1.0)) and py_hypot(0.0, -0.0) == 0.0

