"""Bundle adjustment of the real BAL problems from Python, as crates/cairn-pipeline/tests/bal_real.rs does
from Rust: Ladybug 49-7776 reaches a final cost no higher than Ceres's (1.334432e+04, Ceres 2.1, no
robust loss, default tolerances).

The data live in ../shared/data (CAIRN_DATA overrides it); without them the tests are skipped, unless
CAIRN_REQUIRE_DATA=1, where a missing dataset fails.
"""


import numpy as np
import pytest

import cairn
from conftest import dataset

LADYBUG = "problem-49-7776-pre.txt"
CERES_FINAL_COST = 1.334432e4

def test_bundle_adjust_ladybug_reaches_ceres_cost():
    problem = cairn.read_bal(dataset(f"bal/{LADYBUG}"))
    assert (problem.num_cameras, problem.num_points, problem.num_observations) == (49, 7776, 31843)
    assert problem.cameras.shape == (49, 9) and problem.points.shape == (7776, 3)
    assert problem.observations.shape == (31843, 4)
    initial = problem.cost()
    points_before = problem.points
    summary = cairn.bundle_adjust_bal(problem, num_threads=2)
    assert summary["usable"], summary["message"]
    assert summary["termination"] != "numerical failure"
    # cost() leaves out the observations behind their camera; the solver keeps their residual (BAL's and
    # Ceres's plain projective division), so it starts a little higher: Ceres's 8.509125e+05.
    assert problem.num_points_behind() == 0 or summary["initial_cost"] > initial
    assert summary["initial_cost"] == pytest.approx(8.509125e5, rel=1e-6)
    assert summary["initial_cost"] == pytest.approx(initial, rel=1e-3)
    assert summary["final_cost"] < summary["initial_cost"]
    assert summary["final_cost"] <= CERES_FINAL_COST, summary["report"]
    # Far below where it started (8.5e+05), near Ceres's cost, not just below it.
    assert summary["final_cost"] > 0.9 * CERES_FINAL_COST
    assert summary["num_iterations"] == len(summary["iterations"]) >= 1
    costs = [it["cost"] for it in summary["iterations"]]
    assert all(b <= a * (1 + 1e-12) for a, b in zip(costs, costs[1:]))  # LM never goes up
    # The problem was refined in place: its own cost (without the observations behind) is the final cost.
    assert problem.cost() == pytest.approx(summary["final_cost"], rel=1e-2)  # 31 observations behind
    assert problem.cost() <= summary["final_cost"] * (1 + 1e-9)
    assert not np.array_equal(problem.points, points_before)


def test_read_write_round_trip_and_arrays(tmp_path):
    problem = cairn.read_bal(dataset("bal/dubrovnik-3-7-pre.txt"))
    assert (problem.num_cameras, problem.num_points, problem.num_observations) == (3, 7, 19)
    obs = problem.observations
    np.testing.assert_array_equal(obs[:, 0], problem.camera_indices)
    np.testing.assert_array_equal(obs[:, 1], problem.point_indices)
    assert problem.camera_indices.dtype == np.int64
    out = tmp_path / "copy.txt"
    cairn.write_bal(out, problem)
    again = cairn.read_bal(str(out))
    np.testing.assert_allclose(again.cameras, problem.cameras, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(again.points, problem.points)
    np.testing.assert_array_equal(again.observations, problem.observations)
    assert again.cost() == pytest.approx(problem.cost(), rel=1e-12)
    # The arrays are copies; setting them replaces the problem's values.
    copy = problem.copy()
    pts = copy.points
    pts[:] += 1.0
    np.testing.assert_array_equal(copy.points, problem.points)
    copy.points = pts
    np.testing.assert_array_equal(copy.points, pts)
    assert copy.cost() != problem.cost()
    cams = problem.cameras
    copy.cameras = cams
    np.testing.assert_allclose(copy.cameras, cams, atol=1e-12)
    with pytest.raises(ValueError, match="points"):
        copy.points = np.zeros((6, 3))
    assert "num_cameras=3" in repr(problem)


def test_errors():
    with pytest.raises(FileNotFoundError):
        cairn.read_bal("/nonexistent/problem.txt")
    problem = cairn.read_bal(dataset("bal/dubrovnik-3-7-pre.txt"))
    with pytest.raises(ValueError, match="loss"):
        cairn.bundle_adjust_bal(problem, loss="bogus")
    with pytest.raises(ValueError, match="linear_solver"):
        cairn.bundle_adjust_bal(problem, linear_solver="magic")


def test_small_problem_with_a_robust_loss_and_each_solver():
    base = cairn.read_bal(dataset("bal/dubrovnik-3-7-pre.txt"))
    for solver in ["dense", "sparse", "iterative"]:
        p = base.copy()
        s = cairn.bundle_adjust_bal(p, linear_solver=solver, loss="huber:1.0")
        assert s["usable"], s["message"]
        assert s["linear_solver"] == solver
        # 38 residuals, 48 parameters: every solver can fit the observations (almost) exactly.
        assert s["final_cost"] < 1e-3 * s["initial_cost"]
        assert p.cost() < 1e-3 * base.cost()
