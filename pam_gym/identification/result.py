"""What :func:`pam_gym.identification.identify` found: the fitted plant, its uncertainty, its table and its figure."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pam_gym.identification.fields import FIT_BOUNDS
from pam_gym.identification.replay import Prediction, replay
from pam_gym.physics.params import UNITS, PAMParams
from pam_gym.plotting import figure
from pam_gym.recording import Recording


#: The fitted name of the command delay (a ``Sensing`` field, in control periods).
DELAY_FIELD = "command_delay_periods"
#: 97.5 % quantile of the standard normal: the 95 % interval is value +- Z95 standard errors.
Z95 = 1.959963984540054


class IdentifiabilityWarning(UserWarning):
    """The data cannot pin down some fitted fields (rank-deficient Jacobian or correlation above the limit)."""


class IdentifiabilityError(ValueError):
    """:class:`IdentifiabilityWarning` as an error (``identify(..., unidentifiable="raise")``)."""


@dataclass(frozen=True)
class IdentificationResult:
    """What :func:`identify` found. Values SI; ``units[name]`` names each field's unit.

    Attributes:
        params: the fitted ``PAMParams`` (the other fields as ``initial``).
        initial: the starting parameters.
        command_delay_periods: the command delay [control periods] of the fit, fitted (when ``fit``
            names ``command_delay_periods``) or as given.
        initial_command_delay_periods: the delay given (the search's start when fitted).
        fit: the fitted fields, in order.
        values, standard_errors: per field [its unit]; a standard error is ``inf`` along a
            direction the data do not determine.
        intervals: per field, the 95 % interval ``value +- 1.96 standard error`` (from the
            Jacobian at the optimum; see :mod:`pam_gym.identification`).
        correlation: (p, p) correlation matrix of the fitted values, rows in ``fit`` order.
        singular_values: of the scaled Jacobian at the optimum, largest first.
        rank: numerical rank of that Jacobian.
        fit_nrmse: per recording (in the order given; members of a vector recording in turn),
            ``{"position": ..., "pressure": ...}`` on the fitting data, segmented as fitted.
        residual_std: sqrt(sum(r^2) / (m - p)) of the noise-weighted residuals (about 1 when the
            model explains the data down to the stated noise).
        warnings: the identifiability messages.
        segment_seconds, start_window, warmup_seconds: the segmentation used [s].
        weights: the channel weights used.
        start_pressure_offsets: per segment (recordings in order), the fitted correction [Pa] of
            the start pressure read from the noisy sensor (zeros with ``fit_start_pressure=False``).
        sigma: per recording, the (position [m], pressure [Pa]) noise used as weights.
        cost, nfev, njev, status, message: from ``scipy.optimize.least_squares`` (of the chosen
            delay's fit; nfev and njev summed over the delays tried).
        seconds: wall time of the fit [s].
        delay_profile: when ``command_delay_periods`` is fitted, the least-squares cost at each delay
            [control periods] the search fitted (empty otherwise). Its standard error is NaN and its correlations
            NaN: it is a profile over whole control periods, not a Jacobian estimate.
    """

    params: PAMParams
    initial: PAMParams
    command_delay_periods: int
    initial_command_delay_periods: int
    fit: tuple[str, ...]
    values: dict[str, float]
    standard_errors: dict[str, float]
    intervals: dict[str, tuple[float, float]]
    correlation: np.ndarray
    singular_values: np.ndarray
    rank: int
    fit_nrmse: list[dict[str, float]]
    residual_std: float
    warnings: tuple[str, ...]
    segment_seconds: float | None
    start_window: float
    warmup_seconds: float
    weights: dict[str, float]
    start_pressure_offsets: np.ndarray
    sigma: list[tuple[float, float]]
    cost: float
    nfev: int
    njev: int
    status: int
    message: str
    seconds: float
    units: dict[str, str] = field(default_factory=lambda: {**{k: UNITS[k] for k in FIT_BOUNDS},
                                                           DELAY_FIELD: "control periods"})
    delay_profile: dict[int, float] = field(default_factory=dict)

    def predict(self, recording: Recording, *, segment_seconds: float | None = None) -> Prediction:
        """The fitted plant replaying ``recording`` (member 0 of a vector recording): one free run by default."""
        return replay(recording, self.params, command_delay_periods=self.command_delay_periods,
                      segment_seconds=segment_seconds, start_window=self.start_window)[0]

    def nrmse(self, recording: Recording, *, segment_seconds: float | None = None) -> dict[str, float]:
        """NRMSE of position and pressure of :meth:`predict` on ``recording`` (a held-out one, say)."""
        return self.predict(recording, segment_seconds=segment_seconds).nrmse()

    def contains(self, params: PAMParams, command_delay_periods: int | None = None) -> dict[str, bool]:
        """Whether each fitted field of ``params`` (the truth, in a test) lies inside its 95 % interval; a fitted
        delay is checked against ``command_delay_periods`` (its truth), and left out when that is None."""
        truth = {name: getattr(params, name) for name in self.fit if name != DELAY_FIELD}
        if DELAY_FIELD in self.fit and command_delay_periods is not None:
            truth[DELAY_FIELD] = command_delay_periods
        return {name: self.intervals[name][0] <= value <= self.intervals[name][1] for name, value in truth.items()}

    def _initial(self, name: str) -> float:
        return self.initial_command_delay_periods if name == DELAY_FIELD else getattr(self.initial, name)

    def table(self) -> str:
        """The fitted values with standard errors, 95 % intervals and the fit quality, as text."""
        rows = [f"{'field':<22} {'initial':>12} {'fitted':>12} {'std error':>11} {'95 % interval':>27}  unit"]
        for name in self.fit:
            lo, hi = self.intervals[name]
            se = self.standard_errors[name]
            se_text = "profile" if math.isnan(se) else f"{se:.3g}"  # the command delay's
            rows.append(f"{name:<22} {self._initial(name):>12.6g} {self.values[name]:>12.6g} "
                        f"{se_text:>11} [{lo:>12.6g}, {hi:>12.6g}]  {self.units[name]}")
        pairs = [(abs(self.correlation[i, j]), self.fit[i], self.fit[j])
                 for i in range(len(self.fit)) for j in range(i + 1, len(self.fit))
                 if np.isfinite(self.correlation[i, j])]
        if pairs:
            rho, a, b = max(pairs)
            rows.append(f"largest correlation: {a} / {b} {self.correlation[self.fit.index(a), self.fit.index(b)]:+.3f}")
        if self.delay_profile:
            profile = ", ".join(f"{k}: {c:.6g}" for k, c in self.delay_profile.items())
            rows.append(f"command delay profile (control periods: least-squares cost): {profile}")
        for i, q in enumerate(self.fit_nrmse):
            rows.append(f"fit NRMSE, recording {i}: position {100 * q['position']:.3f} %, "
                        f"pressure {100 * q['pressure']:.3f} %")
        rows.append(f"residual std (noise-weighted) {self.residual_std:.3g}; {self.njev} Jacobians, "
                    f"{self.nfev} evaluations, {self.seconds:.1f} s; {self.message}")
        rows += [f"WARNING: {w}" for w in self.warnings]
        return "\n".join(rows)

    def plot(self, recording: Recording, path, *, segment_seconds: float | None = None):
        """Measured against simulated position and pressure (the paper's Fig. 3), written to ``path``.

        Needs matplotlib (the ``plot`` extra); draws on its own ``Figure`` and Agg canvas
        (:func:`pam_gym.plotting.figure`), so the caller's pyplot backend and figures are left as they
        are. Returns the path."""
        fig = figure(9, 6, "the identification plot")
        pred = self.predict(recording, segment_seconds=segment_seconds)
        q = pred.nrmse()
        ax_x, ax_p = fig.subplots(2, 1, sharex=True)
        ax_x.plot(pred.t, 1e3 * pred.position_measured, lw=0.8, label="measured")
        ax_x.plot(pred.t, 1e3 * pred.position, lw=0.8, ls="--", label="simulated (fitted plant)")
        ax_x.set_ylabel("position [mm]")
        ax_x.set_title(f"position NRMSE {100 * q['position']:.2f} %, pressure NRMSE {100 * q['pressure']:.2f} %")
        ax_x.legend(loc="upper right")
        ax_p.plot(pred.t, 1e-5 * pred.pressure_measured, lw=0.8, label="measured")
        ax_p.plot(pred.t, 1e-5 * pred.pressure, lw=0.8, ls="--", label="simulated (fitted plant)")
        ax_p.set_ylabel("gauge pressure [bar]")
        ax_p.set_xlabel("time [s]")
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        return path
