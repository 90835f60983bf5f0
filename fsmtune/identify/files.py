"""Identification from a file: read an FRF (or time-series) log and fit the plant to it.

:func:`identify_file` is what ``fsmtune identify`` and the pipeline (:mod:`fsmtune.pipeline`)
call. Everything that depends on the user's input — the log itself, the band, the number of
modes, the weighting, whether the band holds enough points — is checked here, where the input
is read, and reported as :class:`~fsmtune.errors.InputError` naming the file. The fit itself
(:func:`~fsmtune.identify.plant_fit.fit_plant`) is then called on a problem it accepts, so any
exception escaping it is a defect, not bad input.
"""
from __future__ import annotations

import math

__all__ = ["identify_file", "min_fit_points"]


def min_fit_points(n_modes: int | str = 1, fit_delay: bool = True) -> int:
    """Fewest points in the band :func:`~fsmtune.identify.plant_fit.fit_plant` fits: the
    number of parameters (3 per mode, plus the delay) + 4 (docs/model.md#plant-identification).

    Parameters
    ----------
    n_modes : int or "auto"
        Resonant modes fitted (``k, wn, zeta`` each), 1 to ``LIMITS["modes"][1]``
        (``fsmtune identify --modes``); ``"auto"`` needs the points of one mode (the order
        search stops where the band runs out of points).
    fit_delay : bool
        Whether the pure delay is a fitted parameter (default ``True``; ``--no-delay``
        fixes it at 0).

    Returns
    -------
    int
        The number of FRF points (frequencies) the band must hold.
    """
    return 3 * (1 if n_modes == "auto" else int(n_modes)) + (1 if fit_delay else 0) + 4


def _check_options(fmin_hz, fmax_hz, n_modes, weighting, max_rms_log_error) -> None:
    from ..errors import InputError
    from .plant_fit import WEIGHTINGS

    for name, v in (("--fmin", fmin_hz), ("--fmax", fmax_hz)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InputError(None, f"{name} must be a positive frequency in Hz, got {v:g}")
    if n_modes != "auto":
        from ..validate import LIMITS, integer

        lo, hi = LIMITS["modes"]
        if isinstance(n_modes, bool) or not isinstance(n_modes, (int, float)):
            raise InputError(None, f"--modes must be 'auto' or an integer {lo}..{hi}, "
                                   f"got {n_modes!r}")
        integer(n_modes, key="--modes", lo=lo, hi=hi)
    if weighting not in WEIGHTINGS:
        raise InputError(None, f"--weighting must be one of {', '.join(WEIGHTINGS)}, got {weighting!r}")
    if max_rms_log_error is not None and not (math.isfinite(max_rms_log_error)
                                              and max_rms_log_error > 0):
        raise InputError(None, f"--max-rms-log-error must be > 0, got {max_rms_log_error:g}")


def _check_band(path, frf, fmin_hz, fmax_hz, n_modes, fit_delay, weighting) -> None:
    """The checks of :func:`fit_plant` that depend on the log: raised as InputError on ``path``
    (same wording as the fit's own ValueError)."""
    from ..errors import InputError

    if fmin_hz is not None and fmax_hz is not None and fmin_hz >= fmax_hz:
        raise InputError(path, f"fmin ({fmin_hz:g} Hz) must be below fmax ({fmax_hz:g} Hz)")
    if weighting == "coherence" and frf.coherence is None:
        raise InputError(path, "weighting='coherence' but the FRF has no coherence")
    n = int(frf.band(fmin_hz, fmax_hz).n)
    need = min_fit_points(n_modes, fit_delay)
    if n < need:
        lo = f"{fmin_hz:g}" if fmin_hz is not None else f"{frf.f_hz[0]:.4g}"
        hi = f"{fmax_hz:g}" if fmax_hz is not None else f"{frf.f_hz[-1]:.4g}"
        raise InputError(path, f"only {n} points in the band {lo}-{hi} Hz, need at least "
                               f"{need} for {need - 4} parameters")


def identify_file(path, fmin_hz=None, fmax_hz=None, fit_delay=True, n_modes="auto",
                  weighting="auto", max_rms_log_error=None):
    """Read ``path`` and fit the plant to it.

    Parameters
    ----------
    path : str or Path
        FRF log, or a ``time_s,input,output`` log (its FRF is estimated first):
        :func:`fsmtune.data.frf.load_frf_log`.
    fmin_hz : float, optional
        Lower end of the fit band (Hz, inclusive, > 0); default the log's first frequency.
    fmax_hz : float, optional
        Upper end of the fit band (Hz, inclusive, > ``fmin_hz``); default the log's last
        frequency.
    fit_delay : bool
        Fit the pure delay (default) or fix it at 0.
    n_modes : int or "auto"
        Resonant modes: ``"auto"`` (default) chooses their number, a single-mode log giving
        the single-mode plant; a number 1 to ``LIMITS["modes"][1]`` asks for that many
        (docs/model.md#plant-identification).
    weighting : {"auto", "none", "coherence"}
        Weights of the log residual: ``"coherence"`` by the log's coherence, ``"auto"`` so
        when the log has one, ``"none"`` uniform.
    max_rms_log_error : float, optional
        Acceptance limit (default
        :data:`~fsmtune.identify.plant_fit.DEFAULT_MAX_RMS_LOG_ERROR`).

    Returns
    -------
    (FRF, PlantFit)
        The fit whether accepted or not (``fit.accepted``; the caller decides).

    Raises
    ------
    InputError
        A bad option, an unreadable or malformed log, a band without enough points.
    """
    from ..data.frf import load_frf_log
    from .plant_fit import DEFAULT_MAX_RMS_LOG_ERROR, fit_plant

    _check_options(fmin_hz, fmax_hz, n_modes, weighting, max_rms_log_error)
    frf = load_frf_log(path)
    _check_band(path, frf, fmin_hz, fmax_hz, n_modes, fit_delay, weighting)
    fit = fit_plant(frf, fmin_hz=fmin_hz, fmax_hz=fmax_hz, fit_delay=fit_delay,
                    n_modes=n_modes if n_modes == "auto" else int(n_modes),
                    weighting=weighting,
                    max_rms_log_error=(DEFAULT_MAX_RMS_LOG_ERROR if max_rms_log_error is None
                                       else max_rms_log_error))
    return frf, fit
