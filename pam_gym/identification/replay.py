"""The replay: a recording's valve commands played through candidate plants, many at once.

Every segment of every track, for every candidate parameter set, is one member of a
:class:`pam_gym.physics.plant.PlantBatch`, so that one compiled pass over the data gives the
residuals of a whole finite-difference Jacobian.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy import signal

from pam_gym.identification.data import (DEFAULT_DELAY_PERIODS, Segment, Track, check_delay, check_segment_seconds,
                                         check_start_window, check_warmup_seconds, cut_segments, read_tracks)
from pam_gym.physics.params import PAMParams
from pam_gym.physics.plant import PlantBatch, check_step_stability
from pam_gym.recording import Recording


def _spool(command: np.ndarray, tau: float, dt: float) -> np.ndarray:
    """Spool position [m^2] at every control instant from rest: s_k+1 = u_k + (s_k - u_k) exp(-dt / tau)."""
    s = np.zeros(command.size + 1)
    if tau <= 0.0:
        s[1:] = command
        return s
    a = math.exp(-dt / tau)
    s[1:] = signal.lfilter([1.0 - a], [1.0, -a], command)
    return s


class BatchReplay:
    """Every segment of every track, simulated for many candidate parameter sets in one batch."""

    def __init__(self, tracks: list[Track], segments: list[Segment]) -> None:
        self.tracks, self.segments = tracks, segments
        groups: dict[tuple[float, float], list[int]] = {}
        for j, seg in enumerate(segments):
            tr = tracks[seg.track]
            groups.setdefault((round(tr.dt, 12), round(tr.physics_dt, 12)), []).append(j)
        self.groups = list(groups.items())

    def run(self, candidates: Sequence[PAMParams],
            offsets: np.ndarray | None = None) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Simulated position [m] and gauge pressure [Pa] per segment: lists (one per segment) of (C, L) arrays.

        ``offsets`` (C, segments) [Pa] are added to each segment's start pressure. A candidate whose
        RK4 step would be unstable gives NaN (the optimiser then shrinks its step)."""
        n_c = len(candidates)
        if offsets is None:
            offsets = np.zeros((n_c, len(self.segments)))
        xs: list[np.ndarray] = [np.empty(0)] * len(self.segments)
        ps: list[np.ndarray] = [np.empty(0)] * len(self.segments)
        for (dt, physics_dt), members in self.groups:
            stable = []
            for c in candidates:
                try:
                    check_step_stability(c, physics_dt)
                    stable.append(True)
                except ValueError:
                    stable.append(False)
            runnable = [c if ok else candidates[0] for c, ok in zip(candidates, stable)]
            if not any(stable):
                for j in members:
                    length = self.segments[j].stop - self.segments[j].start
                    xs[j] = np.full((n_c, length), np.nan)
                    ps[j] = np.full((n_c, length), np.nan)
                continue
            x, p = self._run_group(runnable, members, dt, physics_dt, offsets)
            for slot, j in enumerate(members):
                seg = self.segments[j]
                keep = slice(seg.start - seg.begin, seg.stop - seg.begin)  # the warm-up is not compared
                xj, pj = x[:, slot, keep].copy(), p[:, slot, keep].copy()
                for c, ok in enumerate(stable):
                    if not ok:
                        xj[c], pj[c] = np.nan, np.nan
                xs[j], ps[j] = xj, pj
        return xs, ps

    def _run_group(self, candidates, members, dt, physics_dt, offsets):
        n_c, n_s = len(candidates), len(members)
        segs = [self.segments[j] for j in members]
        length = max(s.stop - s.begin for s in segs)
        commands = np.zeros((length, n_c * n_s))  # time-major: row k is one contiguous command vector
        x0 = np.empty(n_c * n_s)
        v0 = np.empty(n_c * n_s)
        p0 = np.empty(n_c * n_s)
        s0 = np.empty(n_c * n_s)
        spools: dict[tuple[int, int], np.ndarray] = {}
        for c, cand in enumerate(candidates):
            for slot, seg in enumerate(segs):
                m = c * n_s + slot
                tr = self.tracks[seg.track]
                key = (c, seg.track)
                if key not in spools:
                    spools[key] = _spool(tr.command, cand.valve_time_constant, dt)
                commands[:seg.stop - seg.begin, m] = tr.command[seg.begin:seg.stop]
                x0[m], v0[m] = seg.x0, seg.v0
                p0[m] = seg.p0_gauge + offsets[c, members[slot]] + cand.atmospheric_pressure
                s0[m] = spools[key][seg.begin]
        plants = PlantBatch([cand for cand in candidates for _ in segs], physics_dt=physics_dt)
        plants.reset(slice(None), x=x0, v=v0, p=p0)
        plants.state[:, 3] = s0  # the spool where the commands before the segment left it
        state = plants.state
        x = np.empty((length, n_c * n_s))
        p = np.empty((length, n_c * n_s))
        for k in range(length):
            plants.step(commands[k], dt)
            x[k] = state[:, 0]
            p[k] = state[:, 2]
        patm = np.repeat([cand.atmospheric_pressure for cand in candidates], n_s)
        p -= patm
        return (x.T.reshape(n_c, n_s, length), p.T.reshape(n_c, n_s, length))

    def measured(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        seg = self.segments[j]
        tr = self.tracks[seg.track]
        return tr.x[seg.start + 1:seg.stop + 1], tr.p[seg.start + 1:seg.stop + 1]


@dataclass(frozen=True)
class Prediction:
    """A replay of a recording: simulated position [m] and gauge pressure [Pa] at the recording's instants."""

    t: np.ndarray  # [s], (T+1,)
    position: np.ndarray  # simulated [m]
    pressure: np.ndarray  # simulated gauge pressure [Pa]
    position_measured: np.ndarray  # [m]
    pressure_measured: np.ndarray  # [Pa gauge]
    segment_starts: np.ndarray  # sample indices where a segment restarts from the measured state

    def nrmse(self) -> dict[str, float]:
        """NRMSE of position and pressure: RMS error over the range of the measured signal."""
        return {"position": nrmse(self.position[1:], self.position_measured[1:]),
                "pressure": nrmse(self.pressure[1:], self.pressure_measured[1:])}


def nrmse(simulated: np.ndarray, measured: np.ndarray) -> float:
    """RMS(simulated - measured) / (max(measured) - min(measured)), dimensionless (inf for a flat signal)."""
    simulated, measured = np.asarray(simulated, dtype=float), np.asarray(measured, dtype=float)
    span = float(np.max(measured) - np.min(measured))
    rms = float(np.sqrt(np.mean((simulated - measured) ** 2)))
    return rms / span if span > 0 else (0.0 if rms == 0 else math.inf)


def replay(recording: Recording, params: PAMParams, *, command_delay_periods: int = DEFAULT_DELAY_PERIODS,
           segment_seconds: float | None = None, start_window: float = 0.01,
           warmup_seconds: float = 0.0) -> list[Prediction]:
    """Replay ``recording``'s applied commands through the plant ``params``, one :class:`Prediction` per member.

    The commands reach the valve ``command_delay_periods`` control periods late (default: the bench's one).

    ``segment_seconds=None`` is one free run from the recording's start; a number restarts every
    ``segment_seconds`` from the measured state ``warmup_seconds`` before the segment, as
    :func:`identify` fits.
    """
    tracks = read_tracks([recording], check_delay(command_delay_periods))
    segments = cut_segments(tracks, check_segment_seconds(segment_seconds), check_start_window(start_window),
                            params.stroke, check_warmup_seconds(warmup_seconds))
    engine = BatchReplay(tracks, segments)
    xs, ps = engine.run([params])
    out = []
    for i, tr in enumerate(tracks):
        x = np.empty_like(tr.x)
        p = np.empty_like(tr.p)
        x[0], p[0] = tr.x[0], tr.p[0]
        starts = []
        for j, seg in enumerate(segments):
            if seg.track == i:
                x[seg.start + 1:seg.stop + 1] = xs[j][0]
                p[seg.start + 1:seg.stop + 1] = ps[j][0]
                starts.append(seg.start)
        out.append(Prediction(t=recording.t.copy(), position=x, pressure=p, position_measured=tr.x,
                              pressure_measured=tr.p, segment_starts=np.array(starts)))
    return out

