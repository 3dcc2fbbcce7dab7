"""The hot-path logsumexp against SciPy's."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp as scipy_logsumexp

from oacmab._numeric import logsumexp


@pytest.mark.parametrize("axis", [None, 0, 1, 2, -1])
@pytest.mark.parametrize("keepdims", [False, True])
def test_logsumexp_matches_scipy(axis, keepdims) -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 4, 5)) * 300.0  # exp() would overflow without the shift
    a[0, 1, :] = -np.inf
    a[2, :, 3] = -np.inf
    got = logsumexp(a, axis=axis, keepdims=keepdims)
    want = scipy_logsumexp(a, axis=axis, keepdims=keepdims)
    np.testing.assert_allclose(got, want, rtol=1e-13)
    assert np.shape(got) == np.shape(want)


def test_logsumexp_all_minus_inf_and_scalar() -> None:
    assert logsumexp(np.array([-np.inf, -np.inf])) == -np.inf
    assert isinstance(logsumexp(np.array([1.0, 2.0])), float)
    assert logsumexp(np.array([1000.0, 1000.0])) == pytest.approx(1000.0 + np.log(2.0))
