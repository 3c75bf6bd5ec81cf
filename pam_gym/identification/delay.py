"""The command delay's profile: the continuous fit repeated at whole-period delays, the best one kept.

The delay is a whole number of control periods (the simulation's delay line), so it is not a
least-squares variable. The search starts at the given delay and steps one period at a
time towards a lower cost until the profile turns up (within ``delay_periods``). The delay of the
lowest cost is the estimate; its 95 % interval is the set of delays whose profile likelihood ratio
``(sum r_k^2 - sum r_best^2) / s^2`` stays below chi-squared(1) at 95 % (3.84), the search extended
until it does not. Each visited delay costs one full fit.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Callable

import numpy as np

from pam_gym.identification.result import (DELAY_FIELD, Z95, IdentifiabilityError, IdentifiabilityWarning,
                                            IdentificationResult)

#: 95 % quantile of chi-squared with one degree of freedom (Z95 squared): the command delay's profile threshold.
CHI2_1_95 = Z95 ** 2
#: Default upper end [control periods] of the command-delay search.
MAX_FITTED_DELAY_PERIODS = 20


def check_delay_periods(delay_periods) -> tuple[int, int]:
    """``delay_periods`` as (lowest, highest) whole control periods, 0 <= lowest <= highest."""
    try:
        lowest, highest = delay_periods
    except (TypeError, ValueError):
        raise ValueError(f"delay_periods = {delay_periods!r} must be a pair (lowest, highest) of whole control "
                         "periods") from None
    for value in (lowest, highest):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"delay_periods = {delay_periods!r}: {value!r} is outside the allowed range [0, inf) "
                             "(whole control periods)")
    if lowest > highest:
        raise ValueError(f"delay_periods = {delay_periods!r}: the lowest exceeds the highest")
    return int(lowest), int(highest)



def profile_delay(fit_at_delay: Callable[[int], IdentificationResult], initial_periods: int, dt: float, lowest: int,
                  highest: int, *, unidentifiable: str,
                  progress: Callable[[str], None] | None) -> IdentificationResult:
    """The fit ``fit_at_delay(delay [control periods])`` at each delay the search visits, from ``initial_periods``;
    the best one with the delay added as a fitted field (its interval from the profile, its standard error NaN).
    ``dt`` [s] only names the delays in milliseconds in ``progress``."""
    fits: dict[int, IdentificationResult] = {}

    def fit_at(k: int) -> IdentificationResult:
        if k not in fits:
            if progress is not None:
                progress(f"command delay {k} control periods ({1e3 * k * dt:g} ms)")
            with warnings.catch_warnings():
                # each delay's fit warns on its own; only the chosen one's warnings are kept and re-issued
                warnings.simplefilter("ignore", IdentifiabilityWarning)
                fits[k] = fit_at_delay(k)
        return fits[k]

    # descend from the initial delay to the neighbouring minimum of the profile
    best = min(max(initial_periods, lowest), highest)
    while True:
        neighbours = [k for k in (best - 1, best + 1) if lowest <= k <= highest]
        better = min(neighbours, key=lambda k: fit_at(k).cost, default=best)
        if fit_at(better).cost >= fit_at(best).cost:
            break
        best = better
    chosen = fit_at(best)
    s2 = chosen.residual_std ** 2
    # profile likelihood: a delay is inside the 95 % interval while 2 (cost_k - cost_best) / s^2 < chi2(1, 0.95)
    inside = [best]
    for step in (-1, 1):
        k = best + step
        while lowest <= k <= highest and 2.0 * (fit_at(k).cost - chosen.cost) / s2 < CHI2_1_95:
            inside.append(k)
            k += step
    for text in chosen.warnings:
        if unidentifiable == "raise":
            raise IdentifiabilityError(text)
        warnings.warn(text, IdentifiabilityWarning, stacklevel=3)
    p = len(chosen.fit)
    correlation = np.full((p + 1, p + 1), np.nan)
    correlation[:p, :p] = chosen.correlation
    correlation[p, p] = 1.0
    return dataclasses.replace(
        chosen, initial_command_delay_periods=initial_periods, fit=chosen.fit + (DELAY_FIELD,),
        values={**chosen.values, DELAY_FIELD: float(best)},
        standard_errors={**chosen.standard_errors, DELAY_FIELD: math.nan},
        intervals={**chosen.intervals, DELAY_FIELD: (float(min(inside)), float(max(inside)))},
        correlation=correlation, delay_profile={k: fits[k].cost for k in sorted(fits)},
        nfev=sum(f.nfev for f in fits.values()), njev=sum(f.njev for f in fits.values()))

