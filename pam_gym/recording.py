"""One recording format for every episode: simulated, evaluated or measured on a bench.

A :class:`Recording` holds the sampled signals of one episode (or of N episodes
run side by side in a vector environment) together with JSON metadata that
says what produced them. The evaluation harness returns one, a hardware
environment writes them, and training code reads them, so simulated and real
data are handled by the same code.

Time axis
---------
Sample ``k`` is control instant ``t_k`` (``k = 0`` is the reset). ``t`` has
shape ``(T+1,)``; every other channel has shape ``(T+1,)`` for one member or
``(N, T+1)`` for N members recorded together, and all channels share that one
shape. ``t`` is finite and strictly increasing. All arrays are float64.

Channels
--------
:data:`CHANNELS` lists the fixed channels with unit and meaning. The true
state (``position``, ``velocity``, ``pressure``) only exists in simulation: a
recording carries all three or none. ``disturbance``, the external force on the
mass, is known only in simulation too: a bench's recording, and any recording
written before the channel existed, has none (it loads with ``disturbance`` None).
Further channels go in ``extras`` (same shape), each with a unit in ``extra_units``.

File format (schema 1)
----------------------
A recording file is a ZIP archive laid out like numpy's ``.npz``, so
``np.load(path)`` opens it too. Its members, always in this order:

1. ``metadata.json``: UTF-8 JSON written with ``indent=2, sort_keys=True``::

       {"format": "pam-gym recording",
        "schema_version": 1,
        "channels": {"<channel>": "<unit>", ...},   # the fixed channels present
        "extra_units": {"<extra>": "<unit>", ...},
        "metadata": {...}}                          # the caller's metadata

   so ``unzip -p rec.npz metadata.json`` shows everything but the numbers.
2. ``<channel>.npy`` for each fixed channel present, in :data:`CHANNELS` order.
3. ``extra.<name>.npy`` for each extra, sorted by name.

Each ``.npy`` member is written by ``numpy.lib.format.write_array`` with
``allow_pickle=False`` from a C-contiguous array; nothing is ever pickled, in
either direction. Every member carries the timestamp 1980-01-01 00:00:00 and
fixed attributes, so saving equal recordings gives byte-identical files.
Members are stored uncompressed (``ZIP_STORED``): noisy float64 measurements
barely deflate, and stored bytes do not depend on the zlib version or level
of the machine that wrote them, which keeps files reproducible across
machines. The ZIP CRC-32 of every member is checked on load.

A reader refuses a file whose ``schema_version`` is newer than
:data:`SCHEMA_VERSION`; a change that old readers would misread must raise it.
"""

from __future__ import annotations

import io
import json
import math
import operator
import os
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np
import numpy.lib.format  # looked up at call time (``numpy.lib.format.write_array``), so it can be patched

from pam_gym.atomic import atomic_path
from pam_gym.version import __version__

__all__ = ["CHANNELS", "FORMAT", "SCHEMA_VERSION", "Recording", "RecordingError"]

SCHEMA_VERSION = 1
"""Version of the file layout and channel set that this module writes and reads."""

FORMAT = "pam-gym recording"
"""Value of ``"format"`` in ``metadata.json``: tells a recording from any other ZIP."""

CHANNELS: Mapping[str, tuple[str, str]] = MappingProxyType({
    "t": ("s", "time since reset"),
    "reference": ("m", "reference position r(t)"),
    "position_measured": ("m", "measured contraction (what the controller saw)"),
    "velocity_measured": ("m/s", "velocity estimate the controller saw"),
    "pressure_measured": ("Pa gauge", "measured gauge pressure"),
    "action": ("mm^2", "valve opening commanded by the policy"),
    "action_applied": ("mm^2", "valve opening after saturation"),
    "position": ("m", "true contraction (simulation only)"),
    "velocity": ("m/s", "true velocity (simulation only)"),
    "pressure": ("Pa absolute", "true absolute pressure (simulation only)"),
    "disturbance": ("N", "external force on the mass, positive lifting, acting on [t_k, t_k+1) (simulation only)"),
})
"""The fixed channels: name -> (unit, meaning), in file order."""

_TRUE_STATE = ("position", "velocity", "pressure")
_OPTIONAL = (*_TRUE_STATE, "disturbance")  # channels a recording may lack
_SIGNALS = tuple(name for name in CHANNELS if name != "t")  # channels shaped (T+1,) or (N, T+1)
_METADATA_MEMBER = "metadata.json"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # the earliest date ZIP can store: a constant, not the save time
_EXTRA_PREFIX = "extra."


class RecordingError(ValueError):
    """A file could not be read as a pam-gym recording; the message names the file."""


@dataclass(eq=False, repr=False, kw_only=True)
class Recording:
    """The sampled signals of one episode, or of N episodes recorded together.

    Every array is converted to float64 (``np.asarray``: float64 input is not
    copied). ``t`` has shape (T+1,); all other channels and extras share one
    shape, (T+1,) or (N, T+1). Units are those of :data:`CHANNELS`.

    Args:
        t: time since reset [s], (T+1,), finite, strictly increasing, T >= 1.
        reference: reference position r(t) [m].
        position_measured: measured contraction [m].
        velocity_measured: velocity estimate the controller saw [m/s].
        pressure_measured: measured gauge pressure [Pa gauge].
        action: commanded valve opening [mm^2].
        action_applied: valve opening after saturation [mm^2].
        position: true contraction [m], or None (hardware).
        velocity: true velocity [m/s], or None (hardware).
        pressure: true absolute pressure [Pa], or None (hardware).
            ``position``, ``velocity`` and ``pressure`` are given together or not at all.
        disturbance: external force on the mass [N, positive lifting] acting on [t_k, t_k+1) (the
            last sample repeats the one before, like ``action_applied``), or None (hardware, or a
            recording made before the channel existed).
        extras: further channels, name -> array of the channels' shape; names
            are Python identifiers distinct from the fixed channel names.
        extra_units: name -> unit string, exactly one for every extra.
        metadata: JSON-serialisable dict (parameters, scenario, seed, policy ...).
            It is kept in its JSON form (a deep copy; tuples become lists), so a
            recording equals itself loaded back. :meth:`save` adds
            ``schema_version`` and ``package_version``.

    Raises:
        ValueError: naming the channel, its shape and the expected shape, or the
            offending metadata key.
    """

    t: np.ndarray
    reference: np.ndarray
    position_measured: np.ndarray
    velocity_measured: np.ndarray
    pressure_measured: np.ndarray
    action: np.ndarray
    action_applied: np.ndarray
    position: np.ndarray | None = None
    velocity: np.ndarray | None = None
    pressure: np.ndarray | None = None
    disturbance: np.ndarray | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    extra_units: dict[str, str] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t = _check_time(np.asarray(self.t, dtype=np.float64))
        self.reference = np.asarray(self.reference, dtype=np.float64)
        shape = _check_reference_shape(self.reference, len(self.t))

        given = [name for name in _TRUE_STATE if getattr(self, name) is not None]
        if given and len(given) < len(_TRUE_STATE):
            missing = [name for name in _TRUE_STATE if name not in given]
            raise ValueError(f"true state incomplete: {', '.join(given)} given but {', '.join(missing)} "
                             f"missing; give all of {', '.join(_TRUE_STATE)} (simulation) or none (hardware)")
        for name in _SIGNALS:
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, _check_shape(name, np.asarray(value, dtype=np.float64), shape))

        self.extras, self.extra_units = _check_extras(self.extras, self.extra_units, shape)
        if not isinstance(self.metadata, dict):
            raise ValueError(f"metadata must be a dict, got {type(self.metadata).__name__}")
        self.metadata = _json_form(self.metadata, "metadata")

    # ------------------------------------------------------------------ shape

    @property
    def num_members(self) -> int:
        """N: 1 for (T+1,) channels, N for (N, T+1)."""
        return 1 if self.reference.ndim == 1 else self.reference.shape[0]

    @property
    def num_samples(self) -> int:
        """T+1: samples per member, the reset included."""
        return len(self.t)

    @property
    def dt(self) -> float:
        """Median time step [s] (robust to a late step on hardware)."""
        return float(np.median(np.diff(self.t)))

    @property
    def has_true_state(self) -> bool:
        """Whether the true position, velocity and pressure are recorded (simulation)."""
        return self.position is not None

    # ------------------------------------------------------------------ derived

    def member(self, i: int) -> Recording:
        """Member ``i`` (0 <= i < N) as a 1-D recording with its own copies of the arrays.

        Its metadata is this recording's plus ``"member": i``.

        Raises:
            IndexError: ``i`` outside 0 .. N-1.
        """
        i = operator.index(i)  # a numpy integer becomes an int: metadata must stay JSON
        n = self.num_members
        if not 0 <= i < n:
            raise IndexError(f"member {i} out of range: this recording has {n} member(s), 0 to {n - 1}")

        def row(a: np.ndarray | None) -> np.ndarray | None:
            # copies, so editing the member never edits this recording
            return None if a is None else (a.copy() if a.ndim == 1 else a[i].copy())

        return Recording(
            t=self.t.copy(),
            **{name: row(getattr(self, name)) for name in _SIGNALS},
            extras={name: row(a) for name, a in self.extras.items()},
            extra_units=dict(self.extra_units),
            metadata={**self.metadata, "member": i},
        )

    def tracking_error(self) -> np.ndarray:
        """``reference - position`` [m], channel-shaped.

        Uses the true position when recorded (simulation), else the measured one.
        """
        position = self.position if self.position is not None else self.position_measured
        return self.reference - position

    # ------------------------------------------------------------------ comparison

    def __eq__(self, other: object) -> bool:
        """Exact equality: arrays by value (NaN equals NaN), units and metadata by ``==``."""
        if not isinstance(other, Recording):
            return NotImplemented
        if self.extras.keys() != other.extras.keys():
            return False
        pairs = [(getattr(self, name), getattr(other, name)) for name in CHANNELS]
        pairs += [(a, other.extras[name]) for name, a in self.extras.items()]
        for a, b in pairs:
            if (a is None) != (b is None):
                return False
            if a is not None and not np.array_equal(a, b, equal_nan=True):
                return False
        return self.extra_units == other.extra_units and self.metadata == other.metadata

    def __repr__(self) -> str:
        # the arrays are long: show the layout, not the numbers
        return (f"Recording(members={self.num_members}, samples={self.num_samples}, dt={self.dt:g} s, "
                f"true_state={self.has_true_state}, extras={sorted(self.extras)})")

    # ------------------------------------------------------------------ files

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the recording to ``path`` (format: module docstring) and return it as a Path.

        Stamps ``metadata["schema_version"]`` and ``metadata["package_version"]``
        (overwriting any caller values) on this recording too, so it equals what
        :meth:`load` returns. The file appears atomically: it is written to a
        temporary file in the same folder, flushed to disk, then renamed over
        ``path``; a failure leaves any previous file untouched and removes the
        temporary one. Missing parent folders are created.
        """
        path = Path(path)
        metadata = {**self.metadata, "schema_version": SCHEMA_VERSION, "package_version": __version__}
        channels = {name: unit for name, (unit, _) in CHANNELS.items() if getattr(self, name) is not None}
        header = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "channels": channels,
                  "extra_units": self.extra_units, "metadata": metadata}
        text = json.dumps(header, indent=2, sort_keys=True, ensure_ascii=False)  # readable: µ, not \u00b5
        arrays = [(f"{name}.npy", getattr(self, name)) for name in channels]
        arrays += [(f"{_EXTRA_PREFIX}{name}.npy", self.extras[name]) for name in sorted(self.extras)]

        with atomic_path(path) as tmp, open(tmp, "xb") as f, zipfile.ZipFile(f, "w") as zf:
            zf.writestr(_zip_info(_METADATA_MEMBER), text.encode("utf-8"))
            for name, array in arrays:  # one array's bytes in memory at a time
                zf.writestr(_zip_info(name), _npy_bytes(array))
        self.metadata = metadata
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Recording:
        """Read a recording written by :meth:`save`; it equals the saved one exactly.

        Raises:
            FileNotFoundError: no file at ``path`` (other OS errors on opening pass through too).
            RecordingError: the file is truncated, corrupt, not a recording, of a
                newer schema, or inconsistent; the message names the file.
        """
        path = Path(path)
        with open(path, "rb") as f:  # errors opening the file name it already
            try:
                with zipfile.ZipFile(f) as zf:
                    header = _read_header(zf, path)
                    channels, extra_units = _check_header(header, path)
                    arrays = {name: _read_array(zf, f"{name}.npy", path, f"channel {name!r}")
                              for name in channels}
                    extras = {name: _read_array(zf, f"{_EXTRA_PREFIX}{name}.npy", path, f"extra {name!r}")
                              for name in extra_units}
            # NotImplementedError and RuntimeError: zipfile's answers to a flipped flag bit
            # ("compression method not supported", "file is encrypted")
            except (zipfile.BadZipFile, EOFError, zlib.error, OSError, NotImplementedError,
                    RuntimeError) as exc:
                raise RecordingError(f"{path} is not a complete pam-gym recording (truncated or corrupt): "
                                     f"{exc}") from exc
        try:
            return cls(**arrays, extras=extras, extra_units=extra_units, metadata=header["metadata"])
        except ValueError as exc:
            raise RecordingError(f"{path}: {exc}") from exc


# ---------------------------------------------------------------------- validation


def _check_time(t: np.ndarray) -> np.ndarray:
    if t.ndim != 1 or len(t) < 2:
        raise ValueError(f"t has shape {t.shape}, expected (T+1,) with T+1 >= 2 "
                         "(one time axis shared by all members: the reset and at least one step)")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise ValueError(f"t must be finite: t[{bad[0]}] = {float(t[bad[0]])!r}")
    bad = np.flatnonzero(np.diff(t) <= 0.0)
    if bad.size:
        k = bad[0]
        raise ValueError(f"t must be strictly increasing: t[{k}] = {float(t[k])!r} >= "
                         f"t[{k + 1}] = {float(t[k + 1])!r}")
    return t


def _check_reference_shape(reference: np.ndarray, num_samples: int) -> tuple[int, ...]:
    """The channels' shape, set by ``reference``: (T+1,) or (N, T+1) with N >= 1."""
    shape = reference.shape
    if reference.ndim not in (1, 2) or shape[-1] != num_samples or shape[0] == 0:
        raise ValueError(f"reference has shape {shape}, expected (T+1,) = ({num_samples},) or "
                         f"(N, T+1) = (N, {num_samples}) with N >= 1, T+1 = len(t)")
    return shape


def _check_shape(name: str, value: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    if value.shape != shape:
        raise ValueError(f"{name} has shape {value.shape}, expected {shape} "
                         "(the shape of reference: all channels share one shape)")
    return value


def _check_extras(extras: Mapping[str, Any], units: Mapping[str, str],
                  shape: tuple[int, ...]) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    if not isinstance(extras, Mapping) or not isinstance(units, Mapping):
        raise ValueError(f"extras and extra_units must be dicts, got {type(extras).__name__} "
                         f"and {type(units).__name__}")
    checked = {}
    for name, value in extras.items():
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"extra name {name!r} must be a Python identifier (letters, digits, _)")
        if name in CHANNELS:
            raise ValueError(f"extra {name!r} collides with the fixed channel {name!r}; rename it")
        if not isinstance(units.get(name), str):
            raise ValueError(f"extra {name!r} needs a unit string in extra_units, got {units.get(name)!r}")
        checked[name] = _check_shape(f"extra {name!r}", np.asarray(value, dtype=np.float64), shape)
    unused = sorted(set(units) - set(extras), key=str)
    if unused:
        raise ValueError(f"extra_units names {unused}, which are not in extras {sorted(extras)}")
    return checked, dict(units)


def _json_form(value: Any, where: str) -> Any:
    """``value`` as JSON reads it back (a deep copy); ValueError naming the offending key otherwise.

    Checked here, not left to ``json.dumps`` at save time, so the error points at
    the key and comes when the recording is made. Non-finite floats are refused:
    standard JSON has no NaN or infinity, and NaN would break equality on load.
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{where} = {value!r} is not valid JSON; use None or a string")
        return float(value)
    if isinstance(value, (list, tuple)):
        return [_json_form(v, f"{where}[{k}]") for k, v in enumerate(value)]
    if isinstance(value, dict):
        for key in value:
            if not isinstance(key, str):
                raise ValueError(f"{where} has key {key!r} ({type(key).__name__}); JSON keys must be str")
        return {key: _json_form(v, f"{where}[{key!r}]") for key, v in value.items()}
    raise ValueError(f"{where} = {value!r} ({type(value).__name__}) is not JSON-serialisable; "
                     "use None, bool, int, float, str, list or dict (e.g. int(x) or x.tolist() for numpy)")


# ---------------------------------------------------------------------- file helpers


def _zip_info(name: str) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
    info.compress_type = zipfile.ZIP_STORED
    info.create_system = 3  # Unix, on every platform: the default differs on Windows
    info.external_attr = 0o644 << 16  # rw-r--r-- when unzipped
    return info


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    # C order always: equal arrays give equal bytes whatever their memory layout
    numpy.lib.format.write_array(buffer, np.ascontiguousarray(array), allow_pickle=False)
    return buffer.getvalue()


def _read_header(zf: zipfile.ZipFile, path: Path) -> dict[str, Any]:
    if _METADATA_MEMBER not in zf.namelist():
        raise RecordingError(f"{path} is not a pam-gym recording: it has no {_METADATA_MEMBER}")
    try:
        header = json.loads(zf.read(_METADATA_MEMBER).decode("utf-8"))
    except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError alike
        raise RecordingError(f"{path} is not a pam-gym recording: {_METADATA_MEMBER} is not "
                             f"UTF-8 JSON ({exc})") from exc
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        found = header.get("format") if isinstance(header, dict) else header
        raise RecordingError(f"{path} is not a pam-gym recording: {_METADATA_MEMBER} has format "
                             f"{found!r}, expected {FORMAT!r}")
    return header


def _check_header(header: dict[str, Any], path: Path) -> tuple[dict[str, str], dict[str, str]]:
    """The channels listed and the extras' units, once the schema is known to be readable."""
    version = header.get("schema_version")
    if type(version) is not int or version < 1:  # type(): True is an int but no version
        raise RecordingError(f"{path} has schema_version {version!r}, expected a positive integer")
    if version > SCHEMA_VERSION:
        raise RecordingError(f"{path} was written with recording schema {version}, newer than this "
                             f"pam-gym reads ({SCHEMA_VERSION}): upgrade pam-gym")
    for key in ("channels", "extra_units", "metadata"):
        if not isinstance(header.get(key), dict):
            raise RecordingError(f"{path}: {_METADATA_MEMBER} needs an object {key!r}, "
                                 f"got {header.get(key)!r}")
    channels = header["channels"]
    for name, unit in channels.items():
        if name not in CHANNELS:
            raise RecordingError(f"{path} lists unknown channel {name!r}; schema {version} has "
                                 f"{list(CHANNELS)}")
        if unit != CHANNELS[name][0]:
            raise RecordingError(f"{path}: channel {name!r} is in {unit!r}, expected {CHANNELS[name][0]!r}")
    missing = [name for name in CHANNELS if name not in _OPTIONAL and name not in channels]
    if missing:
        raise RecordingError(f"{path} lacks the required channel(s) {missing}")
    return channels, header["extra_units"]


def _read_array(zf: zipfile.ZipFile, member: str, path: Path, what: str) -> np.ndarray:
    try:
        # read() reads the whole member, so the ZIP's CRC-32 is always checked
        data = zf.read(member)
    except KeyError:
        raise RecordingError(f"{path}: {what} is listed in {_METADATA_MEMBER} but its member "
                             f"{member} is missing") from None
    try:
        array = numpy.lib.format.read_array(io.BytesIO(data), allow_pickle=False)
    except ValueError as exc:  # a cut or garbled .npy header or body, or a pickled object array
        raise RecordingError(f"{path} is not a complete pam-gym recording (truncated or corrupt): "
                             f"{member}: {exc}") from exc
    if array.dtype.kind != "f" or array.dtype.itemsize != 8:
        raise RecordingError(f"{path}: {what} ({member}) has dtype {array.dtype}, expected float64")
    return array
