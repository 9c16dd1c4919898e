"""Stage 3's window visibility rule and its settings."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from lemo_phys.errors import ConfigError
from lemo_phys.fit.stage3 import Stage3InfillConfig, window_unobserved


@settings(max_examples=60, deadline=None)
@given(occ=arrays(bool, st.tuples(st.integers(1, 30), st.integers(1, 8))), fraction=st.floats(0.0, 0.99))
def test_window_unobserved_hides_whole_columns_above_the_fraction(occ, fraction):
    out = window_unobserved(occ, fraction)
    assert out.shape == occ.shape and (out >= occ).all()  # never un-hides
    hidden_share = occ.mean(0)
    for m in range(occ.shape[1]):
        if hidden_share[m] > fraction:
            assert out[:, m].all()
        else:
            assert np.array_equal(out[:, m], occ[:, m])


def test_window_unobserved_examples_and_bad_settings():
    occ = np.zeros((10, 3), bool)
    occ[:2, 0] = True  # 20 % of the window
    occ[:1, 1] = True  # 10 %
    out = window_unobserved(occ, 0.1)
    assert out[:, 0].all() and np.array_equal(out[:, 1], occ[:, 1]) and not out[:, 2].any()
    assert np.array_equal(window_unobserved(occ, None), occ)
    with pytest.raises(ValueError, match="window_hidden_fraction"):
        window_unobserved(occ, 1.0)
    with pytest.raises(ConfigError, match="window_hidden_fraction"):
        Stage3InfillConfig(window_hidden_fraction=-0.1)
    with pytest.raises(ConfigError, match="hold_distance_m"):
        Stage3InfillConfig(hold_distance_m=0.0)
