"""Extended state observer (ESO), eq. 9 and 13 (docs/controllers.md#extended-state-observer).

Continuous form, with ``e1 = z1 − y``::

    ż1 = z2 − β01·e1
    ż2 = z3 − β02·e1 + f0(z1, z2) + b0·u
    ż3 = −β03·e1

``β01 = 3·w0``, ``β02 = 3·w0²``, ``β03 = w0³`` (bandwidth parametrisation: with ``f0 = 0`` the
error poles are all at ``−w0``). Options (``ParamSet.options``):

``eso_model``
    ``'plant'`` — ``f0 = −a0·z1 − a1·z2`` (the paper's); ``'none'`` — ``f0 = 0`` (standard linear
    ADRC, ``b0`` a tuning gain).
``eso_disc``
    ``'euler'`` — forward Euler at ``Ts`` (the paper's, as on its DSP); ``'zoh'`` — the augmented
    model ``ξ̇ = A·ξ + B·u`` (``ξ = [x, ẋ, f]``, ``f`` constant) discretised exactly, observer gain
    placed so that the error matrix ``Ad − L·C`` has all three poles at ``p = exp(−w0·Ts)``
    (Ackermann's formula, valid for a symbolic ``w0``).
``eso_form``
    ``'han'`` (Han's DSP ordering, the paper's): ``z ← Ad·z + Bd·u_prev − L·(z1 − y)`` — the
    newest measurement ``y[k]`` is compared with the previous estimate, which is exact when the
    measurement is one frame late (``delay_frames = 1``); ``'current'``: ``z⁻ = Ad·z + Bd·u_prev``,
    ``z ← z⁻ − L·(z⁻1 − y)`` (the current estimator, exact for ``delay_frames = 0``; ``L`` then
    places the poles of ``(I − L·C)·Ad``). Default ``'current'`` for ``zoh`` with
    ``delay_frames = 0`` (there the Han pairing makes the exact-model loop unstable), else
    ``'han'``.
``eso_delay_comp``
    ``True`` (only meaningful for ``delay_frames = D > 0``; needs ``eso_form='han'``): the
    observer runs on the delayed measurement — ``y[k] = x[k−D]`` is compared with the estimate
    of the state at ``k−D`` and the update uses the input applied then, ``u[k−D]`` — and the
    result is predicted forward ``D−1`` samples with the stored inputs ``u[k−D+1..k−1]``
    (``ẑ ← Ad·ẑ + Bd·u``) to the current sample. For ``D = 1`` this is the plain Han form.

Euler: ``Ad = I + Ts·A, Bd = Ts·B, L = Ts·[β01, β02, β03]``. In all forms the observer is fed
the *applied* (saturated) command, and it runs first; the control law uses the updated ``z``.

Caveat (docs/controllers.md#eso-caveat): the Euler ESO with the plant model is unstable on its
own at 1 ms (``a1·Ts = 6.03``): ``Ad − L·C`` has spectral radius > 1. It stays bounded only
while the control law cancels ``f0`` inside it and diverges once ``u`` saturates or is
overridden.
:func:`eso_caveats` computes this from the spectral radius.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from .registry import OPTIONS

__all__ = ["ESO_MODELS", "ESO_DISCS", "ESO_FORMS", "eso_options", "eso_form", "eso_continuous_matrices", "eso_derive",
           "eso_update", "eso_predict", "eso_cancellation", "eso_error_matrix", "eso_spectral_radius", "eso_caveats", "eso_f0"]

ESO_MODELS = OPTIONS["eso_model"].values
ESO_DISCS = OPTIONS["eso_disc"].values
ESO_FORMS = OPTIONS["eso_form"].values


def _choice(ps, name, valid, default):
    v = ps.option(name, default)
    if v not in valid:
        raise ValueError(f"option {name}={v!r} is not valid; valid: {', '.join(map(repr, valid))}")
    return v


def eso_options(ps):
    """``(eso_model, eso_disc, delay_comp)`` of the parameter set ``ps``, validated.

    Defaults ``'plant'`` and ``'euler'``; ``delay_comp`` is true only when option
    ``eso_delay_comp`` is set *and* ``delay_frames > 0``. An invalid value is a ``ValueError``.
    """
    model = _choice(ps, "eso_model", ESO_MODELS, "plant")
    disc = _choice(ps, "eso_disc", ESO_DISCS, "euler")
    comp = bool(ps.option("eso_delay_comp", False)) and ps.delay_frames > 0
    return model, disc, comp


def eso_form(ps) -> str:
    """``'han'`` or ``'current'``: option ``eso_form`` of the parameter set ``ps`` (see the
    module docstring).

    Default: ``'current'`` for ``eso_disc='zoh'`` with ``delay_frames = 0`` (and no delay
    compensation), else ``'han'``. ``eso_delay_comp`` with ``'current'`` is a ``ValueError``.
    """
    _, disc, comp = eso_options(ps)
    default = "current" if disc == "zoh" and ps.delay_frames == 0 else "han"
    form = _choice(ps, "eso_form", ESO_FORMS, default)
    if comp and form != "han":
        raise ValueError("eso_delay_comp needs eso_form='han' (the delayed stream is paired with "
                         "the estimate of the state delay_frames samples back)")
    return form


def eso_continuous_matrices(a0, a1, model):
    """Numeric ``A`` (3×3) and ``B/b0`` (3,) of the augmented model; ``C = [1, 0, 0]``.

    ``a0`` (1/s²) and ``a1`` (1/s) enter only with ``model='plant'`` (option ``eso_model``);
    any other ``model`` gives the pure chain of integrators (``f0 = 0``).
    """
    if model == "plant":
        A = np.array([[0.0, 1.0, 0.0], [-a0, -a1, 1.0], [0.0, 0.0, 0.0]])
    else:
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    return A, np.array([0.0, 1.0, 0.0])


def _num(x, what):
    try:
        return float(x)
    except (TypeError, RuntimeError):
        raise ValueError(f"{what} must be numeric (the ESO matrices are computed from it); "
                         "tune w0 and b0, not a0/a1, symbolically") from None


@functools.lru_cache(maxsize=64)
def _zoh(a0, a1, model, ts):
    """Exact ZOH of the augmented model, ``(Ad, Bd/b0)``: ``[A B; 0 0]`` through the matrix
    exponential. It depends on the plant model and the period only, not on the gains being
    tuned, so the tuner's thousands of constraint evaluations compute it once."""
    from scipy.linalg import expm

    A, Bn = eso_continuous_matrices(a0, a1, model)
    M = np.zeros((4, 4))
    M[:3, :3] = A
    M[:3, 3] = Bn
    E = expm(M * ts)
    Ad, gam = E[:3, :3], E[:3, 3]
    Ad.setflags(write=False)
    gam.setflags(write=False)
    return Ad, gam


def eso_derive(ops, ps, g) -> dict:
    """The ESO constants of the parameter set ``ps`` from the gains ``g`` (``w0``, ``b0``,
    ``a0``, ``a1``: a dict of scalars), computed with the math namespace ``ops``.

    Always: ``beta01 = 3·w0``, ``beta02 = 3·w0²``, ``beta03 = w0³`` (1/s, 1/s², 1/s³).
    Also the discrete matrices as flat scalars ``eso_ad_ij`` (i, j in 1..3), ``eso_bd_i`` and
    ``eso_l_i`` — the numbers the C port uses for either discretisation. ``w0`` and ``b0`` may be
    CasADi symbols; ``a0``, ``a1`` and ``ts_s`` must be numbers.
    """
    model, disc, _ = eso_options(ps)
    w0, b0 = g["w0"], g["b0"]
    ts = ps.ts_s
    a0 = _num(g["a0"], "a0") if model == "plant" else 0.0
    a1 = _num(g["a1"], "a1") if model == "plant" else 0.0
    out = {"beta01": 3.0 * w0, "beta02": 3.0 * w0 * w0, "beta03": w0 * w0 * w0}
    A, Bn = eso_continuous_matrices(a0, a1, model)
    if disc == "euler":
        Ad = np.eye(3) + ts * A
        gam = ts * Bn
        L = [ts * out["beta01"], ts * out["beta02"], ts * out["beta03"]]
    else:
        Ad, gam = _zoh(a0, a1, model, float(ts))
        # Ackermann for the observer: L = φ(Ad)·O⁻¹·e3, φ(z) = (z − p)³, p = exp(−w0 Ts)
        C = np.array([1.0, 0.0, 0.0])
        # prediction form: eig(Ad − L·C); current form: eig((I − L·C)·Ad) = eig(Ad − L·C·Ad),
        # i.e. the same formula with the output map C·Ad
        Cf = C if eso_form(ps) == "han" else C @ Ad
        O = np.vstack([Cf, Cf @ Ad, Cf @ Ad @ Ad])
        v = np.linalg.solve(O, np.array([0.0, 0.0, 1.0]))
        p = ops.exp(-w0 * ts)
        t3, t2, t1 = Ad @ Ad @ Ad @ v, Ad @ Ad @ v, Ad @ v
        L = [float(t3[i]) - 3.0 * p * float(t2[i]) + 3.0 * p * p * float(t1[i]) - p * p * p * float(v[i])
             for i in range(3)]
        out["eso_pole"] = p
    for i in range(3):
        for j in range(3):
            out[f"eso_ad_{i + 1}{j + 1}"] = float(Ad[i, j])
        out[f"eso_bd_{i + 1}"] = float(gam[i]) * b0
        out[f"eso_l_{i + 1}"] = L[i]
    # The laws' model cancellation  u = (u0 + fh − F(ẑ))·ctl_inv_b  with  F = ctl_m1·ẑ1 +
    # ctl_m2·ẑ2 + ctl_m3·ẑ3 = f0(ẑ1, ẑ2) + ẑ3 and ctl_inv_b = 1/b0: eq. 18 as written, for both
    # discretisations. (A zoh-consistent cancellation — the u that makes the observer's own
    # one-step velocity prediction follow ẑ2 + Ts·(u0 + fh) — is not used: it is no more robust;
    # with a1·Ts = 6 any exact-model cancellation loses stability for a 0.4 % error in b.)
    out.update(ctl_m1=-a0, ctl_m2=-a1, ctl_m3=1.0, ctl_inv_b=1.0 / b0)
    return out


def eso_cancellation(g, z):
    """``F(ẑ) = ctl_m1·ẑ1 + ctl_m2·ẑ2 + ctl_m3·ẑ3`` with the derived constants ``g`` and the
    observer states ``z`` — ``f0(ẑ1, ẑ2) + ẑ3``, the term the control law cancels
    (docs/controllers.md#model-cancellation)."""
    return g["ctl_m1"] * z[0] + g["ctl_m2"] * z[1] + g["ctl_m3"] * z[2]


def eso_f0(model, g, z1, z2):
    """The model part ``f0(z1, z2) = −a0·z1 − a1·z2`` when ``model`` (option ``eso_model``) is
    ``'plant'`` (``a0``, ``a1`` from the gains ``g``; ``z1``, ``z2`` the observed position and
    velocity), ``0`` otherwise."""
    if model == "plant":
        return -g["a0"] * z1 - g["a1"] * z2
    return 0.0 * z1


def eso_update(g, z, y, u, form="han"):
    """One observer sample on the flat derived constants ``g``; returns a list of 3 scalars.

    ``form`` (:func:`eso_form`) ``'han'``: ``z ← Ad·z + Bd·u − L·(z1 − y)``; ``'current'``:
    ``z⁻ = Ad·z + Bd·u``, then ``z ← z⁻ − L·(z⁻1 − y)``. ``z`` is a sequence of 3 scalars,
    ``y`` the measurement, ``u`` the applied input that drove the plant over the last period.
    Same arithmetic for numpy and CasADi (and the C port).
    """
    if form == "current":
        zp = eso_predict(g, z, u)
        e1 = zp[0] - y
        return [zp[i - 1] - g[f"eso_l_{i}"] * e1 for i in (1, 2, 3)]
    e1 = z[0] - y
    return [g[f"eso_ad_{i}1"] * z[0] + g[f"eso_ad_{i}2"] * z[1] + g[f"eso_ad_{i}3"] * z[2]
            + g[f"eso_bd_{i}"] * u - g[f"eso_l_{i}"] * e1 for i in (1, 2, 3)]


def eso_predict(g, z, u):
    """Open-loop prediction one sample ahead ``z ← Ad·z + Bd·u`` (delay compensation).

    ``g`` are the derived constants (``eso_ad_ij``, ``eso_bd_i``), ``z`` the 3 observer states,
    ``u`` the applied input of that sample; returns a list of 3 scalars.
    """
    return [g[f"eso_ad_{i}1"] * z[0] + g[f"eso_ad_{i}2"] * z[1] + g[f"eso_ad_{i}3"] * z[2]
            + g[f"eso_bd_{i}"] * u for i in (1, 2, 3)]


def eso_error_matrix(g, form="han"):
    """Numeric error matrix of the observer on its own (3×3), from the derived constants
    ``g``: ``Ad − L·C`` when ``form`` is ``'han'``, ``(I − L·C)·Ad`` for ``'current'``. It is
    also the observer's state matrix with ``u`` and ``y`` as exogenous inputs."""
    Ad = np.array([[float(g[f"eso_ad_{i}{j}"]) for j in (1, 2, 3)] for i in (1, 2, 3)])
    LC = np.zeros((3, 3))
    LC[:, 0] = [float(g[f"eso_l_{i}"]) for i in (1, 2, 3)]
    return Ad - LC if form == "han" else (np.eye(3) - LC) @ Ad


def eso_spectral_radius(g, form="han") -> float:
    """Spectral radius of :func:`eso_error_matrix` of ``g`` and ``form`` (Schur stable when < 1)."""
    return float(np.max(np.abs(np.linalg.eigvals(eso_error_matrix(g, form)))))


def eso_caveats(ps, g) -> list:
    """Human-readable warnings about the ESO design of the parameter set ``ps`` (empty list
    when none).

    ``g`` are derived gains (numbers). Reported: an observer that is unstable on its own
    (spectral radius of ``Ad − L·C`` >= 1), and for the delay-compensated variant a predictor
    ``Ad`` that amplifies (spectral radius > 1).
    """
    model, disc, comp = eso_options(ps)
    out = []
    rho = eso_spectral_radius(g, eso_form(ps))
    if not rho < 1.0:
        a1ts = float(g["a1"]) * ps.ts_s if model == "plant" else math.nan
        out.append(
            f"ESO ({disc}, model {model}) is unstable on its own: spectral radius of Ad - L*C is "
            f"{rho:.3g} >= 1 at Ts = {ps.ts_s:g} s" + (f" (a1*Ts = {a1ts:.3g})" if model == "plant" else "")
            + "; the loop stays bounded only while the control law cancels f0 inside the observer, "
            "and diverges as soon as u saturates or is overridden (docs/controllers.md#eso-caveat)")
    if comp:
        Ad = np.array([[float(g[f"eso_ad_{i}{j}"]) for j in (1, 2, 3)] for i in (1, 2, 3)])
        rad = float(np.max(np.abs(np.linalg.eigvals(Ad))))
        if rad > 1.0 + 1e-9:
            out.append(f"delay-compensating ESO predicts with Ad of spectral radius {rad:.3g} > 1: "
                       f"prediction errors grow by up to {rad ** ps.delay_frames:.3g} over "
                       f"{ps.delay_frames} frame(s)")
    return out
