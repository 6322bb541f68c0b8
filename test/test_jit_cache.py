"""Compiled solvers are cached on disk, keyed by what they were built from."""

import casadi as ca
import numpy as np
import pytest

from uav_landing.nmpc.jit import cache_path, cached_nlpsol


def rosenbrock(a):
    x = ca.SX.sym("x", 2)
    p = ca.SX.sym("p")
    return {"x": x, "p": p, "f": (a - x[0]) ** 2 + p * (x[1] - x[0] ** 2) ** 2, "g": x[0] + x[1]}


OPTS = {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes"}}


@pytest.mark.slow
def test_second_build_loads_the_cached_binary_and_solves_the_same(tmp_path):
    nlp = rosenbrock(1.0)
    first, built = cached_nlpsol("rb", "ipopt", nlp, OPTS, tmp_path)
    assert built and cache_path("rb", "ipopt", nlp, OPTS, tmp_path).is_file()
    again, built_again = cached_nlpsol("rb", "ipopt", nlp, OPTS, tmp_path)
    assert not built_again
    r1 = first(x0=[0, 0], p=100, lbg=-10, ubg=10)
    r2 = again(x0=[0, 0], p=100, lbg=-10, ubg=10)
    np.testing.assert_allclose(np.asarray(r1["x"]).ravel(), [1.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(r2["x"]).ravel(), np.asarray(r1["x"]).ravel(), atol=0)


def test_key_changes_with_the_problem_and_the_options(tmp_path):
    a = cache_path("rb", "ipopt", rosenbrock(1.0), OPTS, tmp_path)
    assert a == cache_path("rb", "ipopt", rosenbrock(1.0), OPTS, tmp_path)
    assert a != cache_path("rb", "ipopt", rosenbrock(2.0), OPTS, tmp_path)
    assert a != cache_path("rb", "ipopt", rosenbrock(1.0), {**OPTS, "ipopt": {"max_iter": 5}}, tmp_path)
    assert a != cache_path("rb", "fatrop", rosenbrock(1.0), OPTS, tmp_path)


def test_a_corrupt_cache_file_is_rebuilt(tmp_path):
    nlp = rosenbrock(1.0)
    path = cache_path("rb", "ipopt", nlp, OPTS, tmp_path)
    path.write_bytes(b"not a casadi file")
    solver, built = cached_nlpsol("rb", "ipopt", nlp, OPTS, tmp_path)
    assert built
    assert np.asarray(solver(x0=[0, 0], p=100, lbg=-10, ubg=10)["x"]).ravel() == pytest.approx([1, 1], abs=1e-6)
