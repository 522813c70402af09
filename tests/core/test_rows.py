"""unique_rows is np.unique(axis=0, return_inverse=True), faster."""

import numpy as np
import pytest

from goral.core.rows import unique_rows


@pytest.mark.parametrize("shape", [(0, 3), (1, 5), (500, 2), (3000, 5)])
def test_unique_rows_is_numpy_s_unique_by_rows(shape):
    rows = np.random.default_rng(shape[0]).integers(-3, 4, shape)
    unique, inverse = unique_rows(rows)
    expected, expected_inverse = np.unique(rows, axis=0, return_inverse=True)
    assert np.array_equal(unique, expected)
    assert np.array_equal(inverse, expected_inverse.reshape(-1))
    assert np.array_equal(unique[inverse], rows)
