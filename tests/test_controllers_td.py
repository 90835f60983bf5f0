"""Tracking differentiator: fhan agrees with Han's 2009 form (the oracle below), guards,
time-optimal step (eq. 3–6)."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fsmtune.controllers.base import NUMPY, casadi_ops
from fsmtune.controllers.td import fhan, td_update


def fhan_han2009(ops, x1, x2, r, h):
    """``fhan`` in Han's 2009 form (indicator terms ``(sgn(y+d) − sgn(y−d))/2``), written
    independently of the package's branch form; same guards for ``r = 0`` and ``h = 0``."""
    def safe(x):
        return ops.if_else(x == 0, 1.0, x)

    d = r * h * h
    a0 = h * x2
    y = x1 + a0
    a1 = ops.sqrt(d * (d + 8.0 * ops.fabs(y)))
    a2 = a0 + ops.sgn(y) * (a1 - d) / 2.0
    sy = (ops.sgn(y + d) - ops.sgn(y - d)) / 2.0
    a = (a0 + y - a2) * sy + a2
    sa = (ops.sgn(a + d) - ops.sgn(a - d)) / 2.0
    f = -r * (a / safe(d) - ops.sgn(a)) * sa - r * ops.sgn(a)
    f_h0 = -r * ops.sgn(x1 + x2 * ops.fabs(x2) / (2.0 * safe(r)))
    f = ops.if_else(h > 0, f, f_h0)
    return ops.if_else(r > 0, f, 0.0 * f)


def test_fhan_forms_agree_on_a_dense_grid():
    r, h = 50.0, 0.01
    x1, x2 = np.meshgrid(np.linspace(-0.05, 0.05, 301), np.linspace(-3.0, 3.0, 301))
    a = fhan(NUMPY, x1, x2, r, h)
    b = fhan_han2009(NUMPY, x1, x2, r, h)
    assert np.max(np.abs(a - b)) <= 1e-9 * r
    # the grid crosses every branch: saturated both ways and the linear region
    assert np.any(a == r) and np.any(a == -r) and np.any(np.abs(a) < 0.99 * r)


@settings(max_examples=300, deadline=None)
@given(x1=st.floats(-1e3, 1e3), x2=st.floats(-1e3, 1e3),
       r=st.floats(1e-3, 1e5), h=st.floats(1e-5, 1.0))
def test_fhan_forms_are_the_same_function(x1, x2, r, h):
    a = float(fhan(NUMPY, x1, x2, r, h))
    b = float(fhan_han2009(NUMPY, x1, x2, r, h))
    assert abs(a) <= r * (1 + 1e-12)
    assert a == pytest.approx(b, rel=1e-7, abs=1e-7 * r)


def test_sign_and_guards():
    assert float(np.sign(0.0)) == 0.0 and float(fhan(NUMPY, 0.0, 0.0, 50.0, 0.01)) == 0.0
    # r = 0: the TD does not move; no division warnings either
    with np.errstate(all="raise"):
        assert float(fhan(NUMPY, 1.0, 2.0, 0.0, 0.01)) == 0.0
        assert float(fhan_han2009(NUMPY, 1.0, 2.0, 0.0, 0.01)) == 0.0
        # h = 0: the continuous bang-bang law −r·sgn(x1 + x2|x2|/(2r))
        assert float(fhan(NUMPY, 1.0, 0.0, 50.0, 0.0)) == -50.0
        assert float(fhan(NUMPY, -1.0, 0.0, 50.0, 0.0)) == 50.0
        assert float(fhan(NUMPY, 1.0, -20.0, 50.0, 0.0)) == 50.0  # would overshoot: brake
        assert float(fhan_han2009(NUMPY, 1.0, -20.0, 50.0, 0.0)) == 50.0
    # the same guards hold symbolically
    import casadi as ca

    ops = casadi_ops()
    x1, x2, r, h = (ca.SX.sym(n) for n in ("x1", "x2", "r", "h"))
    f = ca.Function("f", [x1, x2, r, h], [fhan(ops, x1, x2, r, h)])
    for args in [(1.0, 2.0, 0.0, 0.01), (1.0, -20.0, 50.0, 0.0), (0.3, -0.2, 50.0, 0.01)]:
        assert float(f(*args)) == pytest.approx(float(fhan(NUMPY, *args)), abs=1e-12)


def _td_step_response(step, r_td, h, ts, n):
    v1 = v2 = 0.0
    out = np.empty(n)
    for k in range(n):
        v1, v2, _ = td_update(NUMPY, ts, r_td, h, v1, v2, step)
        v1, v2 = float(v1), float(v2)
        out[k] = v1
    return out


@settings(max_examples=25, deadline=None)
@given(step=st.floats(0.01, 20.0) | st.floats(-20.0, -0.01), r_td=st.floats(10.0, 1e4))
def test_td_reaches_a_step_in_time_optimal_time_without_overshoot(step, r_td):
    """With h = Ts the TD reaches the step within the bang-bang time 2·sqrt(|step|/r) plus a few
    samples, and does not overshoot beyond its own resolution: with the update fsmtune uses
    (``v1 += Ts·v2`` with the old ``v2``, docs/controllers.md#tracking-differentiator) the last
    sample can overshoot by at most r·Ts²/8 (measured bound; the exact double-integrator update
    ``v1 += Ts·v2 + Ts²/2·fh`` has none) — for the paper's r = 50 that is 6e-6 reference
    units."""
    ts = 1e-3
    t_opt = 2.0 * math.sqrt(abs(step) / r_td)
    n = int(t_opt / ts) + 50
    v = _td_step_response(step, r_td, ts, ts, n)
    assert np.max((v - step) * np.sign(step)) <= r_td * ts * ts / 8 * (1 + 1e-6)
    k_reach = int(np.argmax(np.abs(v - step) <= 1e-6 * abs(step)))
    assert abs(v[k_reach] - step) <= 1e-6 * abs(step)
    assert k_reach * ts <= t_opt + 3 * ts


def test_td_with_the_papers_filter_factor_is_slower_but_monotone():
    # h = 0.01 s = 10·Ts (the paper's): a boundary layer of width ~h near the target
    v = _td_step_response(1.0, 50.0, 0.01, 1e-3, 1000)
    assert np.all(np.diff(v) >= -1e-12) and np.all(v <= 1.0 + 1e-9)
    t_opt = 2.0 * math.sqrt(1.0 / 50.0)
    k = int(np.argmax(np.abs(v - 1.0) <= 1e-3))
    assert t_opt <= k * 1e-3 <= t_opt + 5 * 0.01
