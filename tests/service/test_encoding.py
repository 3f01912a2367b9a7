"""The answer encoders' guards: no NaN or infinity ever reaches a JSON answer."""

from __future__ import annotations

import numpy as np
import pytest

from service.answers import encoding
from service.problems import Problem


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_values_that_are_not_finite_are_a_422_naming_the_input(bad):
    values = np.array([0.25, bad, -0.5], dtype=np.float32)
    with pytest.raises(Problem) as err:
        encoding.check_finite(values, "points")
    assert err.value.status == 422 and err.value.field == "points"
    encoding.check_finite(np.array([0.25, -0.5], dtype=np.float32), "points")  # finite: fine
