"""Shared test helpers."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def assert_close(
    actual: npt.ArrayLike,
    expected: npt.ArrayLike,
    *,
    atol: float = 1e-9,
    rtol: float = 1e-7,
    err_msg: str = "",
) -> None:
    """``np.testing.assert_allclose`` that also fails on any NaN or inf in ``actual``."""
    actual_arr = np.asarray(actual, dtype=float)
    assert np.all(np.isfinite(actual_arr)), f"non-finite values in result {err_msg}"
    np.testing.assert_allclose(
        actual_arr, np.asarray(expected, dtype=float), atol=atol, rtol=rtol, err_msg=err_msg
    )
