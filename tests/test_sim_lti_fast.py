"""The fast paths of the linear checks against the plain computations they replace: the modal
frequency response against the batched solve, peak_gain against its solve-only path, the
stacked closed-loop assembly against assemble_closed_loop, and LinearChecks against the
per-loop reference (assemble_closed_loop + excitable_radius + peak_gain by solving)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fsmtune.controllers.base import ParamSet
from fsmtune.plant import PAPER_PLANT
from fsmtune.sim import lti
from fsmtune.sim.discretise import plant_ss
from fsmtune.sim.linear_loop import ClosedLoopStack, assemble_closed_loop
from fsmtune.tune import constraints
from fsmtune.tune.constraints import LinearChecks
from fsmtune.tune.space import feedback_spaces
from fsmtune.tune.stages import _lin_variants

TS = 1e-3


def _random_system(rng, n, radius):
    """A random discrete system whose eigenvalues have moduli up to ``radius``."""
    A = rng.standard_normal((n, n))
    A *= radius / np.max(np.abs(np.linalg.eigvals(A)))
    return A, rng.standard_normal(n), rng.standard_normal(n), float(rng.standard_normal())


def _circle(n=400):
    return np.exp(1j * np.linspace(1e-3, math.pi, n))


@pytest.mark.parametrize("radius", [0.6, 0.97, 1.4])
def test_modal_response_equals_solve_on_random_systems(radius):
    rng = np.random.default_rng(11)
    z = _circle()
    for n in (1, 2, 5, 9, 14):
        A, b, c, d = _random_system(rng, n, radius)
        H = lti.modal_response(A, b, c, d)
        assert H is not None
        ref = lti.freq_response(A, b, c, d, z)
        np.testing.assert_allclose(H(z), ref, rtol=0, atol=1e-10 * np.max(np.abs(ref)))


def test_modal_response_drops_unreachable_and_unseen_states():
    # a Jordan block that w never reaches (a tracking differentiator's double pole) and a state
    # that never reaches the output: both would make the eigenvector matrix singular
    rng = np.random.default_rng(3)
    A0, b0, c0, d = _random_system(rng, 4, 0.8)
    A = np.zeros((7, 7))
    A[:4, :4] = A0
    A[4:6, 4:6] = [[0.9, 1.0], [0.0, 0.9]]          # defective, fed by nothing
    A[:4, 4] = rng.standard_normal(4)                # ... but it drives the core
    A[6, :4] = rng.standard_normal(4)                # reached, never seen
    b = np.concatenate([b0, [0.0, 0.0, 0.3]])
    c = np.concatenate([c0, [0.0, 0.0, 0.0]])
    assert np.linalg.cond(np.linalg.eig(A)[1]) > 1e7   # the whole matrix is nearly defective
    H = lti.modal_response(A, b, c, d)
    assert H is not None
    z = _circle()
    ref = lti.freq_response(A, b, c, d, z)
    np.testing.assert_allclose(H(z), ref, rtol=0, atol=1e-10 * np.max(np.abs(ref)))
    # the last state reaches nothing that c sees: H is the feedthrough
    H0 = lti.modal_response(A, np.eye(7)[6], c, 0.25)
    np.testing.assert_array_equal(H0(z), np.full(z.shape, 0.25 + 0j))


@pytest.mark.parametrize("split", [0.0, 1e-16, 1e-12, 1e-8])
def test_near_defective_falls_back_to_the_schur_form(split):
    # a Jordan block split by sqrt(split): eigenvector matrix of condition ~1e8 (0, 1e-16),
    # ~4e6 (1e-12): Schur form; ~4e4 (1e-8): modal, still accurate
    rng = np.random.default_rng(5)
    J = np.array([[0.7, 1.0, 0.0], [split, 0.7, 1.0], [0.0, 0.0, 0.2]])
    T = rng.standard_normal((3, 3))
    A = T @ J @ np.linalg.inv(T)
    b, c = rng.standard_normal(3), rng.standard_normal(3)
    H = lti.modal_response(A, b, c, 0.1)
    if split < 1e-10:
        assert H is None
        Hs, _ = lti._locator(A, b, c, 0.1)
        z = _circle()
        ref = lti.freq_response(A, b, c, 0.1, z)
        np.testing.assert_allclose(Hs(z), ref, rtol=0, atol=1e-10 * np.max(np.abs(ref)))
    else:
        z = _circle()
        ref = lti.freq_response(A, b, c, 0.1, z)
        np.testing.assert_allclose(H(z), ref, rtol=0, atol=1e-9 * np.max(np.abs(ref)))
    fast = lti.peak_gain(A, b, c, 0.1, TS)
    with lti.solve_path():
        assert lti.peak_gain(A, b, c, 0.1, TS) == fast


@pytest.mark.parametrize("D", [2, 3])
def test_schur_locator_on_defective_loops(D):
    # a delay-compensated observer stores D - 1 past inputs: a nilpotent chain in the loop
    sp = feedback_spaces("improved-adrc", PAPER_PLANT, TS, D)[0]
    ps = ParamSet(sp.kind, TS, D, math.inf, dict(sp.fixed), dict(sp.options))
    lc = LinearChecks(PAPER_PLANT, ps, sp.names, D, TS)
    rng = np.random.default_rng(D)
    n = 0
    for x in rng.random((40, sp.dim)):
        A, B, C, Dm = lc.closed_loop(sp.from_unit(x))
        if not lti.excitable_radius(A, B) < 1.0:
            continue
        b, c, d = B[:, 0], C[0], Dm[0, 0]
        if lti.modal_response(A, b, c, d) is not None:
            continue
        n += 1
        H, tie = lti._locator(A, b, c, d)
        ref = lti.freq_response(A, b, c, d, lc._z)
        np.testing.assert_allclose(H(lc._z), ref, rtol=0, atol=1e-3 * tie * np.max(np.abs(ref)))
    assert n >= 3


def test_non_finite_matrices_are_not_modal():
    A = np.array([[0.5, np.nan], [0.0, 0.2]])
    assert lti.modal_response(A, [1.0, 1.0], [1.0, 0.0], 0.0) is None
    assert lti.modal_response(np.eye(2) * 0.5, [np.inf, 0.0], [1.0, 0.0], 0.0) is None


def test_peak_gain_equals_solve_path_on_random_systems():
    rng = np.random.default_rng(7)
    n_modal = 0
    for _ in range(40):
        n = int(rng.integers(1, 12))
        A, b, c, d = _random_system(rng, n, float(rng.uniform(0.3, 0.999)))
        n_modal += lti.modal_response(A, b, c, d) is not None
        fast = lti.peak_gain(A, b, c, d, TS)
        with lti.solve_path():
            ref = lti.peak_gain(A, b, c, d, TS)
        assert fast == ref
    assert n_modal == 40


def test_solve_path_restores_the_fast_path():
    with lti.solve_path():
        assert lti._SOLVE_ONLY
        with lti.solve_path():
            pass
        assert lti._SOLVE_ONLY
    assert not lti._SOLVE_ONLY


@pytest.mark.parametrize("Dn", [0, 1, 3])
@pytest.mark.parametrize("arch", ["serial", "parallel"])
def test_closed_loop_stack_is_assemble_closed_loop_bit_for_bit(Dn, arch):
    rng = np.random.default_rng(Dn + 10 * (arch == "parallel"))
    plants = [plant_ss(PAPER_PLANT.scaled(k=kf, wn=wf), TS)[:3] for kf, wf in ((1, 1), (1.3, 1), (1, 0.8))]
    nc = 4
    stack = ClosedLoopStack([(p, Dn) for p in plants], nc, arch)
    for _ in range(5):
        ctrl = (rng.standard_normal((nc, nc)), rng.standard_normal((nc, 3)),
                rng.standard_normal((1, nc)), rng.standard_normal((1, 3)))
        got = stack(ctrl)
        for v, p in enumerate(plants):
            for m_got, m_ref in zip(got, assemble_closed_loop(ctrl, p, Dn, arch)):
                assert m_got[v].shape == m_ref.shape
                np.testing.assert_array_equal(m_got[v], m_ref)


def test_closed_loop_stack_refuses_mixed_delays():
    p = plant_ss(PAPER_PLANT, TS)[:3]
    with pytest.raises(ValueError):
        ClosedLoopStack([(p, 1), (p, 2)], 3)


def test_plant_cache_gives_the_plant_ss_numbers_read_only():
    plant = PAPER_PLANT.scaled(k=0.9, wn=1.1)
    got = constraints._plant_ss(plant, TS)
    assert constraints._plant_ss(plant, TS) is got
    for m_got, m_ref in zip(got, plant_ss(plant, TS)[:3]):
        np.testing.assert_array_equal(m_got, m_ref)
        assert not m_got.flags.writeable


def _reference(lc, pv, loops):
    """The checks of one point the plain way: assemble_closed_loop, excitable_radius, the
    solve-only peak_gain, on each of ``loops`` (nominal first)."""
    ctrl = lc.controller_ss(pv)
    out = []
    with np.errstate(all="ignore"), lti.solve_path():
        for k, (pss, dv) in enumerate(loops):
            A, B, C, D = assemble_closed_loop(ctrl, pss, dv, lc.arch or "serial")
            rho = lti.excitable_radius(A, B)
            ms = math.inf
            if k == 0 and rho < 1.0:
                ms = lti.peak_gain(A, B[:, 0], C[0], D[0, 0], TS, lc._w)[0]
            out.append((rho, ms))
    return out


@pytest.mark.parametrize("kind,D", [("improved-adrc", 1), ("adrc", 1), ("pid", 1), ("improved-adrc", 2)])
def test_linear_checks_equal_the_reference_path(kind, D):
    rng = np.random.default_rng(23)
    variants = _lin_variants(PAPER_PLANT, D)
    loops = [(plant_ss(p, TS)[:3], int(d)) for p, d in [(PAPER_PLANT, D)] + variants]
    n_stable = n_modal = 0
    for sp in feedback_spaces(kind, PAPER_PLANT, TS, D):
        ps = ParamSet(sp.kind, TS, D, math.inf, dict(sp.fixed), dict(sp.options))
        lc = LinearChecks(PAPER_PLANT, ps, sp.names, D, TS, (), variants)
        for x in rng.random((40, sp.dim)):
            pv = sp.from_unit(x)
            v = lc(pv)
            ref = _reference(lc, pv, loops)
            assert v.rho_cl == ref[0][0]
            assert v.ms == ref[0][1]
            assert lc.variant_radii(pv) == tuple(r for r, _ in ref[1:])
            with lti.solve_path():
                assert lc(pv) == v
            if v.stable:
                n_stable += 1
                A, B, C, Dm = lc.closed_loop(pv)
                n_modal += lti.modal_response(A, B[:, 0], C[0], Dm[0, 0]) is not None
    assert n_stable >= 10
    # one frame of delay: the fast path is taken; two (a delay-compensated observer's stored
    # inputs, a nilpotent chain) mostly solve
    if D == 1:
        assert n_modal == n_stable


def _excitable_radius_loop(A, B, rtol=lti.EXCITABLE_RTOL):
    """The Hautus test one mode at a time (the form the vectorised one must agree with)."""
    from scipy.linalg import eig

    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    B = np.asarray(B, dtype=float).reshape(n, -1)
    mag = np.abs(np.linalg.eigvals(A))
    if np.max(mag) < 1.0:
        return float(np.max(mag))
    lam, W = eig(A, left=True, right=False)
    mag = np.abs(lam)
    cols = np.linalg.norm(B, axis=0)
    Bn = B[:, cols > 0] / cols[cols > 0]
    keep = np.ones(n, dtype=bool)
    for i in np.flatnonzero(mag >= 1.0):
        simple = np.sum(np.abs(lam - lam[i]) <= 1e-8 * max(1.0, mag[i])) == 1
        w = W[:, i] / np.linalg.norm(W[:, i])
        if simple and (Bn.shape[1] == 0 or np.max(np.abs(w.conj() @ Bn)) <= rtol):
            keep[i] = False
    return float(np.max(mag[keep])) if np.any(keep) else float(np.max(mag[mag < 1.0], initial=0.0))


@pytest.mark.parametrize("offset", [None, 0.0, 1e-7, -1e-7, 1e-3, -1e-3])
def test_vectorised_hautus_test_decides_as_one_mode_at_a_time(offset):
    # modes at 1.3 (made unexcitable, or excitable by exactly about rtol), 1.05 ± 0.2j, a
    # repeated 1.0 (never left out) and stable ones, in a random basis
    rng = np.random.default_rng(17)
    J = np.diag([1.3, 0.5, 1.0, 1.0, 0.2, 0.0, -0.4])
    J[5:7, 5:7] = [[1.05, 0.2], [-0.2, 1.05]]
    T = rng.standard_normal((7, 7))
    A = T @ J @ np.linalg.inv(T)
    from scipy.linalg import eig

    lam, W = eig(A, left=True, right=False)
    w = np.real(W[:, np.argmin(np.abs(lam - 1.3))])
    w /= np.linalg.norm(w)
    u = rng.standard_normal((7, 2))
    u -= np.outer(w, w @ u)                       # orthogonal to the mode at 1.3
    u /= np.linalg.norm(u, axis=0)
    B = u.copy()
    if offset is not None:
        eps = lti.EXCITABLE_RTOL * (1.0 + offset)
        B[:, 0] = (u[:, 0] + eps * w) / math.sqrt(1.0 + eps * eps)
    got = lti.excitable_radius(A, B)
    assert got == _excitable_radius_loop(A, B)
    assert lti.excitable_radius(A, np.zeros((7, 3))) == _excitable_radius_loop(A, np.zeros((7, 3)))
    # excitable at 1.3 exactly when the coupling clearly exceeds rtol
    if offset is None or offset <= -1e-3:
        assert got < 1.3
    elif offset >= 1e-3:
        assert got == pytest.approx(1.3)


def test_vectorised_hautus_test_on_random_unstable_loops():
    rng = np.random.default_rng(29)
    for _ in range(60):
        n = int(rng.integers(1, 10))
        A = rng.standard_normal((n, n)) * rng.uniform(0.3, 1.5)
        B = rng.standard_normal((n, int(rng.integers(0, 4))))
        B[rng.random(B.shape) < 0.5] = 0.0
        assert lti.excitable_radius(A, B) == _excitable_radius_loop(A, B)
