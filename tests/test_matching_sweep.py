"""benchmarks/matching_sweep.py's grid parsing: matching fields, pnp.* settings, the solver by name."""

from __future__ import annotations

import pytest
from conftest import load_benchmark_script


def test_grid_parses_matching_pose_and_solver_values():
    ms = load_benchmark_script("matching_sweep")
    grid = ms.parse_grid(["coarse_k=1,3", "pnp.reprojection_error=8,16", "pnp.method=score_ransac,weighted"])
    assert grid == {"coarse_k": [1, 3], "pnp.reprojection_error": [8.0, 16.0],
                    "pnp.method": ["score_ransac", "weighted"]}  # fmt: skip
    with pytest.raises(SystemExit, match="unknown method"):
        ms.parse_grid(["pnp.method=score_ransac,lmeds"])
    with pytest.raises(SystemExit, match="expected NAME"):
        ms.parse_grid(["pnp.nothing=1"])
