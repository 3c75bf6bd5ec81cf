"""A bench episode's buffer and its recording: filled inside the ticks, written once it has ended.

No I/O happens inside a tick: :class:`EpisodeBuffer` preallocates one row per recorded channel,
and :meth:`EpisodeBuffer.save` writes the :class:`~pam_gym.recording.Recording` after the valve
went safe. A save that fails (a full disk, a folder removed) loses nothing: the recording is
kept in :attr:`EpisodeBuffer.unsaved` and a ``RuntimeWarning`` says so.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from pam_gym.hardware.backend import DaqSample
from pam_gym.recording import Recording

__all__ = ["EpisodeBuffer", "check_recording_dir"]

# Recorded channels, one row each
(_T, _REF, _X, _V, _P, _ACTION, _APPLIED, _WIPER, _EXCITATION, _PRESSURE_V, _VALVE_V, _PERIOD, _LATENESS,
 _SLACK, _ROWS) = range(15)
_EXTRAS = {"wiper_v": (_WIPER, "V"), "excitation_v": (_EXCITATION, "V"), "pressure_v": (_PRESSURE_V, "V"),
           "valve_v": (_VALVE_V, "V"), "period": (_PERIOD, "s"), "lateness": (_LATENESS, "s"),
           "slack": (_SLACK, "s")}


def check_recording_dir(recording_dir: str | os.PathLike | None) -> Path | None:
    """``recording_dir`` as a writable folder (made if missing), or ``ValueError`` saying why not."""
    if recording_dir is None:
        return None
    folder = Path(recording_dir)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"recording_dir = {str(folder)!r} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"recording_dir = {str(folder)!r} cannot be created: {exc.strerror or exc}") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ValueError(f"recording_dir = {str(folder)!r} is not writable")
    return folder


class EpisodeBuffer:
    """Up to ``steps + 1`` samples of one episode (the reset's and one per step)."""

    def __init__(self, steps: int, recording_dir: str | os.PathLike | None = None) -> None:
        self.recording_dir = check_recording_dir(recording_dir)
        self._buffer = np.zeros((_ROWS, steps + 1))
        self.samples = 0
        self.last_path: Path | None = None
        self.unsaved: list[Recording] = []

    def start(self) -> None:
        self.samples = 0

    def add_sample(self, t: float, reference: float, x: float, v: float, p_gauge: float, sample: DaqSample,
                   period: float, lateness: float, slack: float) -> None:
        k = self.samples
        buf = self._buffer
        if k < buf.shape[1]:
            buf[_T, k], buf[_REF, k], buf[_X, k], buf[_V, k], buf[_P, k] = t, reference, x, v, p_gauge
            buf[_WIPER, k], buf[_EXCITATION, k], buf[_PRESSURE_V, k] = sample.position, sample.excitation, \
                sample.pressure
            buf[_PERIOD, k], buf[_LATENESS, k], buf[_SLACK, k] = period, lateness, slack
            self.samples = k + 1

    def add_command(self, action: float, applied: float, volts: float) -> None:
        """The command written after the latest sample."""
        k = self.samples - 1
        buf = self._buffer
        buf[_ACTION, k], buf[_APPLIED, k], buf[_VALVE_V, k] = action, applied, volts

    def recording(self, metadata: dict[str, Any]) -> Recording | None:
        """The episode so far as a :class:`Recording` (None before two samples)."""
        n = self.samples
        if n < 2:
            return None
        buf = self._buffer[:, :n].copy()
        for row in (_ACTION, _APPLIED, _VALVE_V):  # the last sample's command: held (the harness's convention)
            buf[row, n - 1] = buf[row, n - 2]
        return Recording(
            t=buf[_T], reference=buf[_REF], position_measured=buf[_X], velocity_measured=buf[_V],
            pressure_measured=buf[_P], action=buf[_ACTION], action_applied=buf[_APPLIED],
            extras={name: buf[row] for name, (row, _) in _EXTRAS.items()},
            extra_units={name: unit for name, (_, unit) in _EXTRAS.items()},
            metadata={**metadata, "samples": n})

    def save(self, recording: Recording | None) -> Path | None:
        """Write ``recording`` as the folder's next ``episode_NNNN.npz``; on failure keep it in
        :attr:`unsaved` and warn. The path, or None."""
        if recording is None or self.recording_dir is None:
            return None
        try:
            self.last_path = recording.save(self._next_path())
        except OSError as exc:
            self.unsaved.append(recording)
            warnings.warn(f"the episode's recording could not be written to {str(self.recording_dir)!r} ({exc}); "
                          f"it is kept in memory: env.unsaved_recordings[{len(self.unsaved) - 1}], and "
                          "env.episode_recording() until the next reset", RuntimeWarning, stacklevel=4)
            return None
        return self.last_path

    def _next_path(self) -> Path:
        folder = self.recording_dir
        existing = [int(p.stem.split("_")[1]) for p in folder.glob("episode_*.npz")
                    if p.stem.split("_")[1].isdigit()] if folder.exists() else []
        return folder / f"episode_{max(existing, default=0) + 1:04d}.npz"
