"""The phase a tag's multipath ripple implies: Kramers-Kronig for a causal channel.

A tag's two-way channel is ``h(f)^2`` with ``h = D (1 + rho(f))``, ``rho = sum_k a_k
exp(-j 2 pi f tau_k)``. Every excess delay ``tau_k`` is positive (no reflection arrives
before the line of sight) and ``|rho| < 1`` where the line of sight dominates, so ``1 + rho``
is minimum-phase: the imaginary part of ``ln h^2 = 2 ln|h| + 2j arg h`` (the phase the
reflections add) is fixed by its real part (the RSSI ripple they add) as its Hilbert
transform over frequency (Oppenheim & Schafer, "Discrete-Time Signal Processing", 3rd ed.:
§5.6, minimum-phase systems, and ch. 12, the relations between magnitude and phase; for one
echo of delay tau, the phase ripple is the amplitude ripple a quarter period later).

Across the 26 MHz of the FCC band a reader sees a window of it, so the log-amplitude ripple
over a tag's carriers is fitted as a sum of delayed paths on a grid of delays (`DELAYS_S`;
measured indoor RMS delay spreads are 10-50 ns, Hashemi, Proc. IEEE 81(7), 1993), each
delay's coefficients with a Gaussian prior that follows an exponential power-delay profile
and holds the ripple power the carriers show beyond their noise (empirical Bayes; what
changes from one carrier to the next counts as noise, whatever its source), and the same
sum's imaginary part is the phase each carrier carries. The phase-slope range then loses
the slope the reflections gave it.

The line of sight's level (the tag's gain and orientation, the path loss) is the fit's
constant and moves nothing; a reader's per-channel gain ripple, common to every tag,
gives every tag and reference about the same phase, which the references' carrier offsets
take out again. A delay the band barely resolves, under about 10 ns, is left in part: its
ripple is little more than a tilt of the amplitude, which the level and the nearest delays
share.
"""

from __future__ import annotations

import math

import numpy as np

#: The delays of the paths the ripple is fitted with (s): 5 ns steps up to 120 ns, four times
#: `PROFILE_DECAY_S` (98 % of an exponential profile's power). A path delayed beyond the
#: grid would be taken for shorter ones, whose phase slopes are steeper: a 60 ns echo fitted
#: on a 5-40 ns grid moved a synthetic range by up to 1.4 m (`tests/test_ripple.py`).
DELAYS_S = np.arange(5e-9, 120e-9 + 1e-12, 5e-9)
#: The decay of the power-delay profile the coefficients' prior follows (s): indoor profiles
#: fall exponentially with delay (Saleh & Valenzuela, IEEE JSAC 5(2), 1987), with RMS spreads
#: of 10-50 ns (Hashemi 1993); 30 ns is the middle.
PROFILE_DECAY_S = 30e-9
#: Fewest carriers whose ripple is fitted (the grid has 2 x 24 unknowns, the prior the rest).
MIN_CARRIERS = 8
_NEPER_PER_DB = math.log(10.0) / 20.0  # of h^2's amplitude: RSSI in dB is 20 lg|h^2|


def ripple_phase_rad(f_hz: np.ndarray, ripple_db: np.ndarray, noise_db: np.ndarray) -> np.ndarray:
    """Per carrier, the phase (rad, as a reader reports it: growing with path length) that a
    causal channel with this RSSI ripple adds: ``ripple_db`` the carrier's mean RSSI (two-way
    dB, about any level), ``noise_db`` that mean's standard error. Zeros with fewer than
    `MIN_CARRIERS` carriers, or where the ripple is no wider than its noise."""
    f = np.asarray(f_hz, dtype=float)
    ell = np.asarray(ripple_db, dtype=float) * _NEPER_PER_DB
    noise = np.maximum(np.asarray(noise_db, dtype=float) * _NEPER_PER_DB, 1e-6) ** 2
    out = np.zeros(f.size)
    if f.size < MIN_CARRIERS:
        return out
    # what changes from one carrier to the next is noise, whatever its source (the reads', a
    # tag's detuning): a path delayed by 80 ns turns its ripple a quarter radian per 0.5 MHz
    order = np.argsort(f)
    step = np.diff(ell[order])
    white = 0.5 * float(np.mean(step * step))
    if white > np.mean(noise):
        noise = noise * (white / np.mean(noise))
    w = 2.0 * math.pi * (f - f.mean())
    wt = w[:, None] * DELAYS_S[None, :]
    cos, sin = np.cos(wt), np.sin(wt)
    # Re sum c_j exp(-j w tau_j) = sum cr_j cos + ci_j sin; the level is the constant
    design = np.column_stack([np.ones(f.size), cos, sin])
    weight = 1.0 / noise
    level = np.sum(weight * ell) / np.sum(weight)
    ripple_var = float(np.mean((ell - level) ** 2) - np.mean(noise))
    if ripple_var <= 0.0:
        return out
    # each delay's share of the ripple's power, split between its cosine and sine (each of
    # mean square 1/2 over the band): the prior variance of both its coefficients
    share = np.exp(-DELAYS_S / PROFILE_DECAY_S)
    prior = np.tile(ripple_var * share / share.sum(), 2)
    gram = design.T @ (weight[:, None] * design)
    gram[1:, 1:] += np.diag(1.0 / prior)
    coef = np.linalg.solve(gram, design.T @ (weight * ell))
    cr, ci = coef[1:1 + DELAYS_S.size], coef[1 + DELAYS_S.size:]
    # Im sum c_j exp(-j w tau_j) = sum ci_j cos - cr_j sin: the channel's phase, which a
    # reader reports with the opposite sign (its phase grows with distance)
    return -(cos @ ci - sin @ cr)


__all__ = ["DELAYS_S", "MIN_CARRIERS", "PROFILE_DECAY_S", "ripple_phase_rad"]
