"""The recording format (pam_gym.recording): exact round trips, reproducible files, clear errors."""

from __future__ import annotations

import importlib.metadata
import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np
import numpy.lib.format
import pytest

from pam_gym.recording import CHANNELS, SCHEMA_VERSION, Recording, RecordingError

T1 = 51  # samples per member (T+1)
MEASURED = ("reference", "position_measured", "velocity_measured", "pressure_measured", "action",
            "action_applied")
TRUE_STATE = ("position", "velocity", "pressure")
METADATA = {
    "policy": "pid",
    "seed": 7,
    "scenario": {"name": "step", "state": None, "warmup": 0.5},
    "params": {"mass": 0.1, "tiny": 1e-300, "gains": [1.5, 0.1, 3e-7],
               "nested": {"deep": [[1, 2], {"x": -0.0}]}},
    "flag": True,
    "label": "µ-PAM, 6 mm²",
}


def make(members: int | None = None, *, true_state: bool = True, extras: bool = True,
         metadata: dict | None = None) -> Recording:
    """A recording with awkward values: NaN, -0.0, the smallest subnormal, 1e-300, a jittered t."""
    rng = np.random.default_rng(0)
    shape = (T1,) if members is None else (members, T1)
    t = np.arange(T1) * 0.01 + rng.uniform(0.0, 1e-3, T1)
    channels = {name: rng.normal(size=shape) for name in MEASURED}
    channels["velocity_measured"][..., 0] = np.nan  # no estimate before the first step
    channels["action"][..., 1] = -0.0
    channels["action"][..., 2] = 5e-324
    channels["reference"][..., 3] = 1e-300
    if true_state:  # and the external force, known in simulation too
        channels |= {name: rng.normal(size=shape) for name in (*TRUE_STATE, "disturbance")}
    more = {"volts": rng.normal(size=shape), "lateness": rng.uniform(size=shape)} if extras else {}
    units = {"volts": "V", "lateness": "s"} if extras else {}
    return Recording(t=t, **channels, extras=more, extra_units=units,
                     metadata=METADATA if metadata is None else metadata)


def arrays_of(rec: Recording) -> dict[str, np.ndarray | None]:
    return {**{name: getattr(rec, name) for name in CHANNELS},
            **{f"extra.{name}": a for name, a in rec.extras.items()}}


def rewrite(path: Path, replace: dict[str, bytes | None]) -> None:
    """Rewrite the ZIP at ``path``, replacing members (None drops one)."""
    with zipfile.ZipFile(path) as zf:
        members = {name: zf.read(name) for name in zf.namelist()}
    for name, content in replace.items():
        if content is None:
            del members[name]
        else:
            members[name] = content
    with zipfile.ZipFile(path, "w") as zf:
        for name, content in members.items():
            zf.writestr(name, content)


def header_of(path: Path) -> dict:
    with zipfile.ZipFile(path) as zf:
        return json.loads(zf.read("metadata.json").decode("utf-8"))


def npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    numpy.lib.format.write_array(buffer, array, allow_pickle=False)
    return buffer.getvalue()


# --------------------------------------------------------------------------- round trip


@pytest.mark.parametrize("members", [None, 3])
@pytest.mark.parametrize("true_state", [True, False])
@pytest.mark.parametrize("extras", [True, False])
def test_round_trip_is_bit_exact(tmp_path, members, true_state, extras):
    rec = make(members, true_state=true_state, extras=extras)
    loaded = Recording.load(rec.save(tmp_path / "rec.npz"))

    assert loaded == rec
    assert loaded.has_true_state is true_state
    assert sorted(loaded.extras) == (["lateness", "volts"] if extras else [])
    for name, a in arrays_of(rec).items():
        b = arrays_of(loaded)[name]
        if a is None:
            assert b is None, name
            continue
        assert b.dtype == np.float64 and b.shape == a.shape, name
        assert b.tobytes() == a.tobytes(), name  # bit for bit: -0.0, NaN payload, subnormals
    assert loaded.extra_units == rec.extra_units
    assert loaded.metadata == rec.metadata
    assert loaded.metadata["params"]["tiny"] == 1e-300 and loaded.metadata["params"]["gains"][1] == 0.1


def test_save_stamps_versions_and_keeps_the_callers_metadata(tmp_path):
    rec = make(metadata={**METADATA, "schema_version": 0, "package_version": "stale"})
    path = rec.save(tmp_path / "rec.npz")

    stamped = {**METADATA, "schema_version": SCHEMA_VERSION,
               "package_version": importlib.metadata.version("pam-gym")}
    assert rec.metadata == stamped
    assert Recording.load(path).metadata == stamped
    assert header_of(path)["metadata"] == stamped


def test_metadata_is_kept_in_json_form():
    caller = {"state": (0.01, 0.0, 3e5), "nested": {"a": [1]}}
    rec = make(metadata=caller)
    assert rec.metadata == {"state": [0.01, 0.0, 3e5], "nested": {"a": [1]}}
    caller["nested"]["a"].append(2)  # a deep copy: later edits by the caller do not leak in
    assert rec.metadata["nested"]["a"] == [1]


def test_save_creates_the_parent_folder_and_returns_the_path(tmp_path):
    target = tmp_path / "a" / "b" / "rec.npz"
    assert make().save(str(target)) == target
    assert target.is_file()


def test_arrays_are_converted_to_float64():
    t = [0, 1, 2]
    rec = Recording(t=t, reference=[1, 2, 3], position_measured=[0, 1, 2], velocity_measured=[0, 0, 0],
                    pressure_measured=[0, 0, 0], action=[1, 1, 1], action_applied=[1, 1, 1],
                    extras={"flag": [True, False, True]}, extra_units={"flag": "1"})
    for a in [*(getattr(rec, n) for n in ("t", *MEASURED)), rec.extras["flag"]]:
        assert isinstance(a, np.ndarray) and a.dtype == np.float64
    np.testing.assert_array_equal(rec.extras["flag"], [1.0, 0.0, 1.0])


# --------------------------------------------------------------------------- the file


def test_saving_twice_gives_identical_bytes(tmp_path):
    a = make(3).save(tmp_path / "a.npz")
    b = make(3).save(tmp_path / "b.npz")
    assert a.read_bytes() == b.read_bytes()
    first = a.read_bytes()
    make(3).save(a)  # over itself
    assert a.read_bytes() == first


def test_equal_recordings_give_identical_bytes_whatever_the_extras_order_and_layout(tmp_path):
    rec = make(3)
    reordered = Recording(**{n: getattr(rec, n) for n in CHANNELS},
                          extras={k: np.asfortranarray(rec.extras[k]) for k in reversed(rec.extras)},
                          extra_units=dict(reversed(rec.extra_units.items())), metadata=rec.metadata)
    assert reordered == rec
    assert rec.save(tmp_path / "a.npz").read_bytes() == reordered.save(tmp_path / "b.npz").read_bytes()


def test_numpy_opens_the_file(tmp_path):
    rec = make(3)
    path = rec.save(tmp_path / "rec.npz")
    with np.load(path) as npz:  # allow_pickle=False is numpy's default
        assert set(npz.files) == {"metadata.json", *CHANNELS, "extra.volts", "extra.lateness"}
        for name, a in arrays_of(rec).items():
            assert np.array_equal(npz[name], a, equal_nan=True), name


def test_metadata_json_is_human_readable(tmp_path):
    rec = make(extras=True, true_state=False)
    path = rec.save(tmp_path / "rec.npz")
    with zipfile.ZipFile(path) as zf:
        raw = zf.read("metadata.json").decode("utf-8")
        infos = zf.infolist()
    header = json.loads(raw)

    assert header["format"] == "pam-gym recording"
    assert header["schema_version"] == 1
    assert header["channels"] == {n: CHANNELS[n][0] for n in ("t", *MEASURED)}
    assert header["channels"]["pressure_measured"] == "Pa gauge" and header["channels"]["t"] == "s"
    assert header["extra_units"] == {"volts": "V", "lateness": "s"}
    assert header["metadata"] == rec.metadata
    assert "µ-PAM, 6 mm²" in raw  # UTF-8 text, not \u escapes
    assert [i.filename for i in infos] == ["metadata.json", *(f"{n}.npy" for n in ("t", *MEASURED)),
                                           "extra.lateness.npy", "extra.volts.npy"]
    assert {i.date_time for i in infos} == {(1980, 1, 1, 0, 0, 0)}
    assert {i.compress_type for i in infos} == {zipfile.ZIP_STORED}


def test_channels_table_is_complete():
    assert list(CHANNELS) == ["t", *MEASURED, *TRUE_STATE, "disturbance"]
    assert CHANNELS["disturbance"][0] == "N"
    assert CHANNELS["action"][0] == "mm^2" and CHANNELS["pressure"][0] == "Pa absolute"
    assert all(isinstance(unit, str) and description for unit, description in CHANNELS.values())


# --------------------------------------------------------------------------- load errors


def test_newer_schema_is_refused(tmp_path):
    path = make().save(tmp_path / "rec.npz")
    header = header_of(path) | {"schema_version": 99}
    rewrite(path, {"metadata.json": json.dumps(header).encode()})
    with pytest.raises(RecordingError, match="upgrade pam-gym") as info:
        Recording.load(path)
    assert str(path) in str(info.value) and "99" in str(info.value)


@pytest.mark.parametrize("version", [0, -1, "1", 1.0, None, True])
def test_invalid_schema_version_is_refused(tmp_path, version):
    path = make().save(tmp_path / "rec.npz")
    rewrite(path, {"metadata.json": json.dumps(header_of(path) | {"schema_version": version}).encode()})
    with pytest.raises(RecordingError, match="positive integer") as info:
        Recording.load(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("cut", ["half", "last 100 bytes", "empty"])
def test_truncated_file_is_refused(tmp_path, cut):
    path = make(3).save(tmp_path / "rec.npz")
    data = path.read_bytes()
    path.write_bytes({"half": data[: len(data) // 2], "last 100 bytes": data[:-100], "empty": b""}[cut])
    with pytest.raises(RecordingError, match="truncated or corrupt") as info:
        Recording.load(path)
    assert str(path) in str(info.value)


def test_flipped_bit_in_the_data_is_refused(tmp_path):
    path = make().save(tmp_path / "rec.npz")
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("action.npy")
    data = bytearray(path.read_bytes())
    data[info.header_offset + 200] ^= 0x01  # inside action.npy's numbers (ZIP_STORED)
    path.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="truncated or corrupt") as err:
        Recording.load(path)
    assert str(path) in str(err.value)


def test_random_bytes_are_refused(tmp_path):
    path = tmp_path / "noise.npz"
    path.write_bytes(np.random.default_rng(1).bytes(4096))
    with pytest.raises(RecordingError, match="truncated or corrupt") as info:
        Recording.load(path)
    assert str(path) in str(info.value)


def test_other_npz_is_not_a_recording(tmp_path):
    path = tmp_path / "plain.npz"
    np.savez(path, t=np.arange(3.0))
    with pytest.raises(RecordingError, match="is not a pam-gym recording") as info:
        Recording.load(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("content", [b"{not json", json.dumps({"format": "something else"}).encode(),
                                     json.dumps([1, 2]).encode()])
def test_foreign_metadata_is_not_a_recording(tmp_path, content):
    path = make().save(tmp_path / "rec.npz")
    rewrite(path, {"metadata.json": content})
    with pytest.raises(RecordingError, match="is not a pam-gym recording") as info:
        Recording.load(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("member, named", [("position_measured.npy", "position_measured"),
                                           ("pressure.npy", "pressure"),
                                           ("extra.volts.npy", "volts")])
def test_missing_member_is_named(tmp_path, member, named):
    path = make().save(tmp_path / "rec.npz")
    rewrite(path, {member: None})
    with pytest.raises(RecordingError, match="missing") as info:
        Recording.load(path)
    assert str(path) in str(info.value) and named in str(info.value)


def test_required_channel_absent_from_the_listing_is_named(tmp_path):
    path = make().save(tmp_path / "rec.npz")
    header = header_of(path)
    del header["channels"]["action"]
    rewrite(path, {"metadata.json": json.dumps(header).encode(), "action.npy": None})
    with pytest.raises(RecordingError, match="action") as info:
        Recording.load(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("change", ["unknown channel", "wrong unit"])
def test_listing_that_does_not_match_the_schema_is_refused(tmp_path, change):
    path = make().save(tmp_path / "rec.npz")
    header = header_of(path)
    if change == "unknown channel":
        header["channels"]["torque"] = "N m"
    else:
        header["channels"]["position"] = "mm"
    rewrite(path, {"metadata.json": json.dumps(header).encode()})
    with pytest.raises(RecordingError, match="torque" if change == "unknown channel" else "'mm'") as info:
        Recording.load(path)
    assert str(path) in str(info.value)


def test_inconsistent_shape_on_load_names_file_and_channel(tmp_path):
    path = make().save(tmp_path / "rec.npz")
    rewrite(path, {"action.npy": npy(np.zeros(T1 - 1))})
    with pytest.raises(RecordingError, match=r"action has shape \(50,\), expected \(51,\)") as info:
        Recording.load(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("array", [np.arange(T1), np.zeros(T1, dtype=np.float32)])
def test_non_float64_member_is_refused(tmp_path, array):
    path = make().save(tmp_path / "rec.npz")
    rewrite(path, {"velocity.npy": npy(array)})
    with pytest.raises(RecordingError, match="velocity.*expected float64") as info:
        Recording.load(path)
    assert str(path) in str(info.value)


def test_pickled_member_is_refused(tmp_path):
    path = make().save(tmp_path / "rec.npz")
    buffer = io.BytesIO()
    numpy.lib.format.write_array(buffer, np.array([{"x": 1}] * T1, dtype=object), allow_pickle=True)
    rewrite(path, {"action.npy": buffer.getvalue()})
    with pytest.raises(RecordingError, match="action.npy") as info:
        Recording.load(path)
    assert str(path) in str(info.value)


def test_missing_file_is_named(tmp_path):
    path = tmp_path / "nowhere.npz"
    with pytest.raises(FileNotFoundError, match="nowhere.npz"):
        Recording.load(path)


# --------------------------------------------------------------------------- construction errors


def kwargs(**changes) -> dict:
    rec = make(3)
    return {**{n: getattr(rec, n) for n in CHANNELS}, "extras": rec.extras, "extra_units": rec.extra_units,
            "metadata": rec.metadata, **changes}


def test_mismatched_shape_names_the_channel():
    with pytest.raises(ValueError, match=r"pressure_measured has shape \(3, 50\), expected \(3, 51\)"):
        Recording(**kwargs(pressure_measured=np.zeros((3, T1 - 1))))
    with pytest.raises(ValueError, match=r"velocity has shape \(2, 51\), expected \(3, 51\)"):
        Recording(**kwargs(velocity=np.zeros((2, T1))))
    with pytest.raises(ValueError, match=r"extra 'volts' has shape \(51,\), expected \(3, 51\)"):
        Recording(**kwargs(extras={"volts": np.zeros(T1), "lateness": np.zeros((3, T1))}))


@pytest.mark.parametrize("shape", [(T1 - 1,), (3, T1 - 1), (1, 3, T1), (0, T1), ()])
def test_reference_shape_must_fit_t(shape):
    with pytest.raises(ValueError, match=r"reference has shape .* expected \(T\+1,\) = \(51,\)"):
        Recording(**kwargs(reference=np.zeros(shape)))


@pytest.mark.parametrize("t, match", [
    (np.array([0.0, 0.1, 0.1, 0.3]), r"strictly increasing: t\[1\] = 0.1 >= t\[2\] = 0.1"),
    (np.array([0.0, 0.2, 0.1, 0.3]), r"strictly increasing: t\[1\]"),
    (np.array([0.0, np.nan, 0.2, 0.3]), r"finite: t\[1\] = nan"),
    (np.array([0.0]), r"t has shape \(1,\)"),
    (np.zeros((2, 4)), r"t has shape \(2, 4\)"),
])
def test_bad_time_axis_is_refused(t, match):
    n = t.shape[-1]
    with pytest.raises(ValueError, match=match):
        Recording(t=t, **{name: np.zeros(n) for name in MEASURED})


@pytest.mark.parametrize("metadata, match", [
    ({"params": {"seed": np.int64(3)}}, r"metadata\['params'\]\['seed'\] = .*3\)? \(int64\) is not JSON"),
    ({"gains": [1.0, object()]}, r"metadata\['gains'\]\[1\]"),
    ({"limit": float("nan")}, r"metadata\['limit'\] = nan is not valid JSON"),
    ({"x": {1: "a"}}, r"metadata\['x'\] has key 1 \(int\)"),
    (["not", "a", "dict"], r"metadata must be a dict"),
])
def test_non_json_metadata_is_refused(metadata, match):
    with pytest.raises(ValueError, match=match):
        Recording(**kwargs(metadata=metadata))


@pytest.mark.parametrize("given", [("position",), ("position", "velocity"), ("pressure",)])
def test_partial_true_state_is_refused(given):
    dropped = {name: None for name in TRUE_STATE if name not in given}
    with pytest.raises(ValueError, match="true state incomplete") as info:
        Recording(**kwargs(**dropped))
    assert all(name in str(info.value) for name in dropped)


@pytest.mark.parametrize("extras, units, match", [
    ({"volts": np.zeros((3, T1))}, {}, r"extra 'volts' needs a unit string"),
    ({"volts": np.zeros((3, T1))}, {"volts": None}, r"extra 'volts' needs a unit string"),
    ({}, {"volts": "V"}, r"extra_units names \['volts'\], which are not in extras"),
    ({"position": np.zeros((3, T1))}, {"position": "m"}, r"collides with the fixed channel 'position'"),
    ({"raw volts": np.zeros((3, T1))}, {"raw volts": "V"}, r"'raw volts' must be a Python identifier"),
])
def test_bad_extras_are_refused(extras, units, match):
    with pytest.raises(ValueError, match=match):
        Recording(**kwargs(extras=extras, extra_units=units))


# --------------------------------------------------------------------------- members, errors, properties


def test_member_is_the_row():
    rec = make(3)
    one = rec.member(1)
    assert one.num_members == 1 and one.reference.shape == (T1,)
    for name, a in arrays_of(rec).items():
        b = arrays_of(one)[name]
        assert b is None if a is None else np.array_equal(b, a if name == "t" else a[1], equal_nan=True), name
    assert one.metadata == {**rec.metadata, "member": 1}
    one.position[0] = 123.0  # its own copy
    assert rec.position[1, 0] != 123.0
    assert rec.member(np.int64(2)).metadata["member"] == 2  # a numpy index still gives JSON metadata


def test_member_of_a_single_recording():
    rec = make(true_state=False)
    only = rec.member(0)
    assert np.array_equal(only.reference, rec.reference) and not only.has_true_state
    assert only.metadata["member"] == 0
    with pytest.raises(IndexError, match="1 member"):
        rec.member(1)


@pytest.mark.parametrize("i", [3, -1, 10])
def test_member_out_of_range(i):
    with pytest.raises(IndexError, match=rf"member {i} out of range: .* 3 member\(s\), 0 to 2"):
        make(3).member(i)


@pytest.mark.parametrize("true_state", [True, False])
def test_tracking_error_uses_the_true_position_when_recorded(true_state):
    rec = make(3, true_state=true_state)
    position = rec.position if true_state else rec.position_measured
    assert not np.array_equal(rec.position_measured, make(3).position)  # the two differ: the test can tell
    np.testing.assert_array_equal(rec.tracking_error(), rec.reference - position)
    assert rec.tracking_error().shape == (3, T1)


def test_properties():
    rec = make(3)
    assert (rec.num_members, rec.num_samples, rec.has_true_state) == (3, T1, True)
    assert rec.dt == pytest.approx(float(np.median(np.diff(rec.t))), rel=0, abs=0)
    assert 0.009 < rec.dt < 0.011
    assert make(true_state=False).num_members == 1 and not make(true_state=False).has_true_state
    assert "members=3" in repr(rec) and "samples=51" in repr(rec)


def test_equality_is_exact():
    rec = make(3)
    assert rec == make(3)  # NaN equals NaN
    changed = make(3)
    changed.action[0, 5] = np.nextafter(changed.action[0, 5], np.inf)
    assert rec != changed
    assert rec != make(3, true_state=False)
    assert rec != make(3, extras=False)
    assert rec != make(3, metadata={**METADATA, "seed": 8})
    assert rec != "not a recording"


# --------------------------------------------------------------------------- atomic save


def test_failed_save_leaves_the_previous_file_and_no_temporary(tmp_path, monkeypatch):
    path = make().save(tmp_path / "rec.npz")
    before = path.read_bytes()
    calls = []
    real = numpy.lib.format.write_array

    def fail_after_first(*args, **kwargs):
        calls.append(1)
        if len(calls) > 1:
            raise OSError("disk full (simulated)")
        return real(*args, **kwargs)

    monkeypatch.setattr(numpy.lib.format, "write_array", fail_after_first)
    other = make(3, metadata={"other": True})
    with pytest.raises(OSError, match="disk full"):
        other.save(path)

    assert len(calls) == 2  # it did fail midway, after writing a member
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["rec.npz"]
    assert "schema_version" not in other.metadata  # a failed save stamps nothing
