"""Loop analysis of a hysteresis log (docs/model.md#hysteresis-identification): the input's
turning points, its excitation cycles grouped into blocks of equal amplitude, and the width,
area and amplitude of each block's last full cycle (:func:`analyze_loops`).

Width and area are measured on *smoothed branches* (local quadratic regression of output on
input along each branch), so output noise does not inflate the width.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["LoopMetrics", "analyze_loops", "turning_points", "branch_width", "BLOCK_RTOL",
           "CLOSURE_RTOL", "REVERSAL_FRACTION", "SMOOTH_BANDWIDTH"]

#: relative tolerance on the amplitude (and centre) for two cycles to be in the same block.
BLOCK_RTOL = 0.05
#: a cycle counts (is closed) when its two minima differ by at most this fraction of its range;
#: the cycle that straddles an amplitude change does not.
CLOSURE_RTOL = 0.10
#: a reversal counts when the input comes back by this fraction of its peak-to-peak.
REVERSAL_FRACTION = 0.02
#: kernel half-width of the branch smoother, as a fraction of the loop's input range.
SMOOTH_BANDWIDTH = 0.1



def turning_points(u, fraction: float = REVERSAL_FRACTION) -> np.ndarray:
    """Indices of the reversals (alternating maxima and minima) of the input samples ``u``.

    A running extreme becomes a turning point once the input has come back from it by more than
    ``fraction·ptp(u)`` (``fraction`` default :data:`REVERSAL_FRACTION`); small wiggles (noise
    in a measured input) are ignored. The first sample and the last running extreme are
    included.
    """
    u = np.asarray(u, dtype=float)
    thr = fraction * float(np.ptp(u))
    tps = []
    i_ext = 0
    direction = 0  # +1 rising, -1 falling, 0 unknown
    for k in range(1, u.size):
        if direction >= 0 and u[k] > u[i_ext] or direction <= 0 and u[k] < u[i_ext]:
            if direction == 0 and abs(u[k] - u[0]) > thr:
                direction = 1 if u[k] > u[0] else -1
            i_ext = k
            continue
        if abs(u[k] - u[i_ext]) > thr:
            if direction != 0:
                tps.append(i_ext)
            direction = -1 if u[k] < u[i_ext] else 1
            i_ext = k
    # The ends count as reversals too (a log that starts or stops at an extreme holds a full
    # cycle there); a cycle cut short at an end is rejected later by the closure test.
    if tps and tps[0] != 0:
        tps.insert(0, 0)
    if tps and i_ext != tps[-1]:
        tps.append(i_ext)
    return np.asarray(tps, dtype=int)


#: grid points × branch samples evaluated at once by the branch smoother (bounds its memory
#: on a long slow cycle: a few tens of MB whatever the branch length)
_SMOOTH_CHUNK = 1_000_000


def _smooth_branch(u, y, grid, bandwidth):
    """Local quadratic regression of ``y`` on ``u`` (Gaussian kernel) evaluated at ``grid``."""
    step = max(1, _SMOOTH_CHUNK // max(u.size, 1))
    return np.concatenate([_smooth_at(u, y, grid[i:i + step], bandwidth)
                           for i in range(0, grid.size, step)])


def _smooth_at(u, y, grid, bandwidth):
    d = (u[None, :] - grid[:, None]) / bandwidth
    w = np.exp(-0.5 * d * d)
    x = u[None, :] - grid[:, None]
    s0, s1, s2 = w.sum(1), (w * x).sum(1), (w * x * x).sum(1)
    s3, s4 = (w * x ** 3).sum(1), (w * x ** 4).sum(1)
    t0, t1, t2 = (w * y).sum(1), (w * x * y).sum(1), (w * x * x * y).sum(1)
    M = np.stack([np.stack([s0, s1, s2], -1), np.stack([s1, s2, s3], -1),
                  np.stack([s2, s3, s4], -1)], -2)
    rhs = np.stack([t0, t1, t2], -1)
    return np.linalg.solve(M + 1e-12 * np.eye(3) * s0[:, None, None], rhs[..., None])[:, 0, 0]


def branch_width(u_up, y_up, u_down, y_down, bandwidth: float | None = None,
                 n_grid: int = 201):
    """Width and area of one loop from its ascending and descending branches.

    Parameters
    ----------
    u_up : array
        Input samples of the ascending branch (input rising).
    y_up : array
        Output samples of the ascending branch.
    u_down : array
        Input samples of the descending branch.
    y_down : array
        Output samples of the descending branch.
    bandwidth : float, optional
        Smoother half-width as a fraction of the loop's input range (default
        ``SMOOTH_BANDWIDTH``).
    n_grid : int
        Number of equally spaced inputs at which the branches are compared.

    Returns
    -------
    width_pct : float
        Largest gap between the branches at equal input, % of the smoothed loop's output p-p.
    area : float
        ∫ (y_down − y_up) du, absolute value (input·output units).
    output_pp : float
        Output peak-to-peak of the smoothed loop.
    grid, y_up_s, y_down_s : numpy.ndarray
        The common inputs and the smoothed branches there (for plots).
    """
    bandwidth = SMOOTH_BANDWIDTH if bandwidth is None else bandwidth
    lo = max(np.min(u_up), np.min(u_down))
    hi = min(np.max(u_up), np.max(u_down))
    h = bandwidth * (hi - lo)
    grid = np.linspace(lo, hi, n_grid)
    ya = _smooth_branch(np.asarray(u_up, float), np.asarray(y_up, float), grid, h)
    yd = _smooth_branch(np.asarray(u_down, float), np.asarray(y_down, float), grid, h)
    gap = yd - ya
    area_signed = float(np.trapezoid(gap, grid))
    sign = 1.0 if area_signed >= 0 else -1.0
    pp = float(max(ya.max(), yd.max()) - min(ya.min(), yd.min()))
    width = float(np.max(sign * gap)) / pp * 100.0 if pp > 0 else 0.0
    return max(width, 0.0), abs(area_signed), pp, grid, ya, yd


@dataclass(frozen=True)
class LoopMetrics:
    """Metrics of one excitation amplitude, measured on its last full cycle.

    Attributes
    ----------
    amplitude : float
        Input amplitude (half peak-to-peak) of the measured cycle, input units.
    width_pct : float
        Largest vertical branch gap at equal input, % of the loop's output peak-to-peak.
    area : float
        Loop area ∮ y du (input·output units, e.g. V·µm).
    center : float
        Input mid-point of the cycle.
    output_pp : float
        Output peak-to-peak of the (smoothed) loop, output units.
    n_cycles : int
        Full cycles found at this amplitude.
    t_start_s, t_end_s : float
        Time span of the measured cycle (minimum → maximum → minimum of the input).
    """

    amplitude: float
    width_pct: float
    area: float
    center: float
    output_pp: float
    n_cycles: int
    t_start_s: float
    t_end_s: float

    def to_dict(self) -> dict:
        """The fields as a dict (an entry of ``metrics.loops`` in ``hysteresis.json``)."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, d) -> "LoopMetrics":
        """Inverse of :meth:`to_dict`."""
        return cls(**{k: (int(d[k]) if k == "n_cycles" else float(d[k]))
                      for k in cls.__dataclass_fields__})


def _cycles(u):
    """Full cycles as (i_min, i_max, i_min_next) index triples."""
    tp = turning_points(u)
    out = []
    for a, b, c in zip(tp, tp[1:], tp[2:]):
        if u[a] < u[b] > u[c]:
            out.append((int(a), int(b), int(c)))
    return out


def analyze_loops(t, u, y, path=None):
    """Split a log into cycles and amplitude blocks; measure each block's last full cycle.

    Parameters
    ----------
    t : array
        Sample instants (s).
    u : array
        Input samples (input units).
    y : array
        Output samples (output units).
    path : optional
        File name for error messages.

    A cycle is minimum → maximum → minimum of the input (turning points with a 2 % dead band),
    kept when its two minima agree within ``CLOSURE_RTOL`` of its range; consecutive kept cycles
    whose amplitude and centre agree within ``BLOCK_RTOL`` of the amplitude form a block. When
    any block has two or more cycles, single-cycle blocks (amplitude transitions) are dropped.

    Returns
    -------
    loops : list of LoopMetrics
        One per block of equal amplitude, in the order they occur in the log.
    cycles : list of (int, int, int)
        The measured cycle of each block as sample indices (min, max, next min), for plots.

    Raises
    ------
    InputError
        No full cycle (minimum → maximum → minimum) of the input in the log, or a measured
        cycle whose branches cannot be smoothed (too few distinct samples) or give non-finite
        metrics.
    """
    t, u, y = (np.asarray(a, dtype=float) for a in (t, u, y))
    blocks = _amplitude_blocks(u, _closed_cycles(u, path))
    loops, measured = [], []
    for _, _, members in blocks:
        a, b, c, amp, centre = members[-1]
        try:
            width, area, pp, *_ = branch_width(u[a:b + 1], y[a:b + 1], u[b:c + 1], y[b:c + 1])
        except np.linalg.LinAlgError:
            raise InputError(path, f"the loop of amplitude {amp:.4g} (t = {t[a]:g} .. {t[c]:g} s) "
                                   "cannot be measured: too few distinct samples on a branch") \
                from None
        if not all(np.isfinite((width, area, pp))):
            raise InputError(path, f"the loop of amplitude {amp:.4g} (t = {t[a]:g} .. {t[c]:g} s) "
                                   "gives non-finite metrics (a sample far outside the log's "
                                   "range?)")
        loops.append(LoopMetrics(float(amp), width, area, float(centre), pp, len(members),
                                 float(t[a]), float(t[c])))
        measured.append((a, b, c))
    return loops, measured


def _closed_cycles(u, path):
    """The full cycles of ``u`` whose two minima agree within ``CLOSURE_RTOL`` of the cycle's
    range; an :class:`~fsmtune.errors.InputError` naming ``path`` when there is none."""
    cyc = _cycles(u)
    if not cyc:
        raise InputError(path, "no full cycle of the excitation (input minimum -> maximum -> "
                               "minimum) found; a hysteresis log needs at least one period")
    closed = [(a, b, c) for a, b, c in cyc
              if abs(u[a] - u[c]) <= CLOSURE_RTOL * (u[b] - min(u[a], u[c]))]
    if not closed:
        raise InputError(path, "no closed cycle of the excitation (the input's minima before "
                               f"and after a maximum differ by more than {CLOSURE_RTOL:.0%} "
                               "of the cycle's range in every cycle)")
    return closed


def _amplitude_blocks(u, closed):
    """Consecutive ``closed`` cycles of equal amplitude and centre (within ``BLOCK_RTOL``) as
    ``(amplitude, centre, [(a, b, c, amp, centre), ...])`` blocks, transitions dropped."""
    blocks = []
    for a, b, c in closed:
        amp = 0.5 * (u[b] - 0.5 * (u[a] + u[c]))
        centre = 0.5 * (u[b] + 0.5 * (u[a] + u[c]))
        if blocks:
            amp0, c0, members = blocks[-1]
            if abs(amp - amp0) <= BLOCK_RTOL * amp0 and abs(centre - c0) <= BLOCK_RTOL * amp0:
                members.append((a, b, c, amp, centre))
                continue
        blocks.append((amp, centre, [(a, b, c, amp, centre)]))
    # A single cycle between steady blocks is the transition of an amplitude change, not an
    # excitation level: when some amplitude was held for two cycles or more, drop such
    # singletons. (A sweep, where every cycle differs, keeps them all.)
    if any(len(m) >= 2 for _, _, m in blocks):
        blocks = [b for b in blocks if len(b[2]) >= 2]
    return blocks
