"""The compiled rotation logarithm (:mod:`cbf_gym.kernels.se3`) against :func:`cbf_gym.core.se3.matrix_to_rotvec`.

The reference's scalar path does the same operations; the two agree to rounding (1e-15 rad, most of them to
the last bit: the compiled ``atan2`` and divisions may round differently). The reference itself is checked
against the exponential map in ``tests/core/test_se3.py``.
"""

from __future__ import annotations

import numpy as np

from cbf_gym.core import se3
from cbf_gym.kernels import se3 as se3_kernel


def _rotations(rng: np.random.Generator) -> np.ndarray:
    """Random rotations, then rotations of angles near 0 (the series), near pi (the quaternion branches) and
    the identity and exact half turns about each axis."""
    axes = rng.normal(size=(400, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi, 100), 10.0 ** rng.uniform(-9, -3, 100),
                             np.pi - 10.0 ** rng.uniform(-9, -2, 100), np.full(100, np.pi)])
    rotations = se3.rotvec_to_matrix(axes * angles[:, None])
    exact = np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])])
    return np.concatenate([rotations, exact])


def test_constants_match_the_reference_module():
    assert se3_kernel.SMALL_ANGLE == se3.SMALL_ANGLE


def test_matrix_to_rotvec_matches_the_reference():
    for m in _rotations(np.random.default_rng(11)):
        got = np.array(se3_kernel.matrix_to_rotvec(m))
        np.testing.assert_allclose(got, se3.matrix_to_rotvec(m), rtol=0, atol=1e-15, err_msg=str(m))
        got_t = np.array(se3_kernel.matrix_to_rotvec(m.T))  # a transposed view: any layout
        np.testing.assert_allclose(got_t, se3.matrix_to_rotvec(m.T.copy()), rtol=0, atol=1e-15)


def test_the_observation_kernel_cache_is_keyed_on_this_file():
    """The env's observation kernel inlines :func:`matrix_to_rotvec`: an edit here must recompile it
    (:mod:`cbf_gym.kernels.cache`)."""
    import hashlib

    from envs.mobile_cbf_v0 import _observations

    stamp = _observations._cache._impl.locator.get_source_stamp()
    assert hashlib.sha256(open(se3_kernel.__file__, "rb").read()).digest() in stamp[1]
