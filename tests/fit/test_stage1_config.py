"""Stage 1's iteration budget per weight stage."""

from __future__ import annotations

import pytest

from lemo_phys.errors import ConfigError
from lemo_phys.fit.stage1 import Stage1Config


def test_final_iterations_caps_only_the_last_weight_stage():
    cfg = Stage1Config(iterations=40, final_iterations=8)
    n = len(cfg.schedule)
    assert n >= 2
    assert [cfg.stage_iterations(k) for k in range(n)] == [40] * (n - 1) + [8]
    assert [Stage1Config(iterations=30).stage_iterations(k) for k in range(n)] == [30] * n


@pytest.mark.parametrize("kwargs", [dict(iterations=0), dict(final_iterations=0), dict(root_iterations=-1)])
def test_bad_iteration_counts_are_config_errors(kwargs):
    with pytest.raises(ConfigError):
        Stage1Config(**kwargs)
