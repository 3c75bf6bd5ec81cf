"""Recordings as a Minari dataset for offline RL, and its episodes back as recordings.

`Minari <https://minari.farama.org>`_ is the Farama Foundation's format for offline-RL
datasets. :func:`export_minari` converts :class:`~pam_gym.recording.Recording` files (simulated,
evaluated or measured on a bench: one format) into one, without running an environment, and
:func:`load_recordings` reads its episodes back. This is the only module that imports
``minari`` (the extra ``[minari]``: ``minari[hdf5]``, which stores the dataset in HDF5).

An episode of the dataset is one member of a recording with T+1 samples (the reset and T steps):

* ``observations`` (T+1, 5), float64, SI units: the columns of :data:`OBSERVATION_COLUMNS`,
  measured position [m], velocity estimate [m/s], measured gauge pressure [Pa], reference [m]
  and the previous applied valve opening [mm^2] (0 at the reset). These are what a recording
  holds; the environments' scaled 8-vector also has the reference's derivatives, which it does not.
* ``actions`` (T, 1), float64: the applied valve opening [mm^2] of each step (what moved the
  plant; the action space is the valve's range, from the recording's metadata).
* ``rewards`` (T,): the environments' reward (:class:`~pam_gym.task.TrackingReward`), from the
  measured error after the step and the change of the applied opening. On a bench it is the
  env's own number; in simulation the recording keeps the measured position as the float32
  observation gave it, so the reward differs from the env's in the 7th digit.
* ``terminations`` / ``truncations`` (T,): the last step terminates an episode that ended in a
  bench fault (``metadata["ended"] == "fault"``) and truncates every other one. Its reward is
  that of the last sample, as for every step (the env returns 0 for a step that faults, but a
  recording does not tell whether its last sample is that step's reading or the one before).
* ``infos``, (T+1,) each: ``t`` [s], ``action`` (commanded) and ``action_applied`` [mm^2], the
  true ``position``, ``velocity``, ``pressure`` and the external force ``disturbance`` [N] where the
  recording has them (simulation), and the recording's extras under
  ``extras`` (volts and timing on a bench); each episode's metadata keeps the recording's own
  (``recording_metadata``, JSON) and the extras' units, so :func:`load_recordings` returns
  recordings equal to the exported ones, bit for bit.

The dataset goes where Minari keeps them: ``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pam_gym.physics.params import PAMParams
from pam_gym.recording import Recording
from pam_gym.task import TrackingReward, check_reward

__all__ = ["OBSERVATION_COLUMNS", "export_minari", "load_recordings"]

#: The observation's columns: (recording channel, unit); the last one is the applied opening of the step before.
OBSERVATION_COLUMNS = (("position_measured", "m"), ("velocity_measured", "m/s"), ("pressure_measured", "Pa gauge"),
                       ("reference", "m"), ("previous_action_applied", "mm^2"))
_SIMULATED = ("position", "velocity", "pressure", "disturbance")  # the channels a bench's recording lacks
_METADATA_KEY = "recording_metadata"  # marks an episode written here


def _minari():
    """minari, or one line saying how to install it, before any work."""
    try:
        import minari
        import h5py  # noqa: F401  (minari's HDF5 storage imports these when a dataset is written or read)
        import PIL  # noqa: F401
    except ImportError as exc:
        raise ModuleNotFoundError(f"Minari datasets need the extra [minari] (pip install 'pam-gym[minari]'): "
                                  f"{exc}") from None
    return minari


def _valve_limit(recording: Recording, where: str) -> float:
    """The valve limit [mm^2] a recording was made with: the harness writes it, a bench env writes its plant."""
    meta = recording.metadata
    if "valve_limit_mm2" in meta:
        limits = np.atleast_1d(np.asarray(meta["valve_limit_mm2"], dtype=float))
    elif isinstance(meta.get("environment"), dict) and "params" in meta["environment"]:
        params = meta["environment"]["params"]
        limits = np.array([PAMParams.from_dict(p).max_valve_area * 1e6
                           for p in (params if isinstance(params, list) else [params])])
    else:
        raise ValueError(f"{where}: its metadata names no valve limit ('valve_limit_mm2' or "
                         "'environment'/'params'), which the dataset's action space needs")
    if not np.all(limits == limits[0]):
        raise ValueError(f"{where}: its members have different valve limits {sorted(set(limits.tolist()))} mm^2; "
                         "one dataset has one action space")
    return float(limits[0])


def _episode(member: Recording, reward: TrackingReward, episode_id: int):
    """One member as an ``EpisodeBuffer`` (layout: module docstring)."""
    from minari.data_collector import EpisodeBuffer

    applied = member.action_applied
    previous = np.concatenate(([0.0], applied[:-1]))  # the observation's previous action: 0 at the reset
    observations = np.stack([member.position_measured, member.velocity_measured, member.pressure_measured,
                             member.reference, previous], axis=1)
    steps = member.num_samples - 1
    error = member.reference[1:] - member.position_measured[1:]
    rewards = reward(error, applied[:-1] - previous[:-1])
    terminated = member.metadata.get("ended") == "fault"
    terminations = np.zeros(steps, dtype=bool)
    truncations = np.zeros(steps, dtype=bool)
    (terminations if terminated else truncations)[-1] = True
    infos: dict[str, Any] = {"t": member.t, "action": member.action, "action_applied": applied}
    infos.update({name: getattr(member, name) for name in _SIMULATED if getattr(member, name) is not None})
    if member.extras:
        infos["extras"] = dict(member.extras)
    return EpisodeBuffer(id=episode_id, observations=observations, actions=applied[:-1, None], rewards=rewards,
                         terminations=terminations, truncations=truncations, infos=infos)


def export_minari(recordings: Sequence[Recording | str | os.PathLike[str]], dataset_id: str, *,
                  reward: TrackingReward | None = None, description: str | None = None,
                  algorithm_name: str | None = None, author: str | None = None, author_email: str | None = None,
                  code_permalink: str | None = None):
    """Write ``recordings`` (objects or files) as the Minari dataset ``dataset_id``, one episode per member.

    Args:
        recordings: at least one; all with the same valve limit (the action space).
        dataset_id: Minari's ``[namespace/]name-v<version>``, e.g. ``"pam/bench-pid-v0"``; not yet taken.
        reward: the reward's weights (default: the environments' ``TrackingReward()``).
        description, algorithm_name, author, author_email, code_permalink: the dataset's metadata
            (Minari warns about each one left out; the default description names the layout).

    Returns:
        the ``minari.MinariDataset``.

    Raises:
        ValueError: no recordings, a taken or malformed ``dataset_id``, recordings with other valve
            limits or none named; nothing is written then. ``RecordingError`` for a file that is not a
            recording. ``ModuleNotFoundError`` without minari.
    """
    minari = _minari()
    from gymnasium import spaces
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.storage.datasets_root_dir import get_dataset_path

    reward = check_reward(reward)
    if isinstance(recordings, (str, os.PathLike, Recording)):
        recordings = [recordings]
    if len(recordings) == 0:
        raise ValueError("export_minari needs at least one recording")
    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError) as exc:  # TypeError: an id without its version
        raise ValueError(f"dataset_id = {dataset_id!r} is not a Minari dataset id "
                         f"([namespace/]name-v<version>, e.g. 'pam/bench-pid-v0'): {exc}") from None
    if Path(get_dataset_path(dataset_id)).exists():
        raise ValueError(f"dataset_id = {dataset_id!r} is taken: {get_dataset_path(dataset_id)} exists "
                         "(choose another name or version, or remove it with minari.delete_dataset)")

    loaded = [(str(r), Recording.load(r)) if not isinstance(r, Recording) else (f"recording {k}", r)
              for k, r in enumerate(recordings)]
    limits = {where: _valve_limit(rec, where) for where, rec in loaded}
    if len(set(limits.values())) > 1:
        raise ValueError(f"the recordings have different valve limits {limits} mm^2; one dataset has one "
                         "action space: export them as separate datasets")
    limit = next(iter(limits.values()))

    buffers, metadatas = [], []
    for where, recording in loaded:
        for i in range(recording.num_members):
            member = recording if recording.reference.ndim == 1 else recording.member(i)
            buffers.append(_episode(member, reward, len(buffers)))
            metadatas.append({"source": where, "member": i, "extra_units": json.dumps(member.extra_units),
                              _METADATA_KEY: json.dumps(member.metadata, sort_keys=True)})
    observation_space = spaces.Box(-math.inf, math.inf, (len(OBSERVATION_COLUMNS),), np.float64)
    action_space = spaces.Box(-limit, limit, (1,), np.float64)
    columns = ", ".join(f"{name} [{unit}]" for name, unit in OBSERVATION_COLUMNS)
    with warnings.catch_warnings():
        # recordings come from no gymnasium env whose spaces are these: no env spec is right, not an omission
        warnings.filterwarnings("ignore", message="`eval_env` is set to None", category=UserWarning)
        warnings.filterwarnings("ignore", message="env_spec is None", category=UserWarning)
        dataset = minari.create_dataset_from_buffers(
            dataset_id, buffers, observation_space=observation_space, action_space=action_space,
            description=description or (f"pam-gym recordings ({len(buffers)} episodes). Observation: {columns}. "
                                        f"Action: applied valve opening [mm^2]. Reward: {reward!r}."),
            algorithm_name=algorithm_name, author=author, author_email=author_email, code_permalink=code_permalink,
            requirements=["pam-gym"])
    dataset.storage.update_episode_metadata(metadatas, range(len(buffers)))
    return dataset


def load_recordings(dataset) -> list[Recording]:
    """The episodes of a dataset written by :func:`export_minari` (a ``MinariDataset`` or its id), as
    recordings equal to the exported ones (one member each); ``ValueError`` for another dataset."""
    minari = _minari()
    if isinstance(dataset, str):
        dataset = minari.load_dataset(dataset)
    indices = [int(i) for i in dataset.episode_indices]
    recordings = []
    for episode, meta in zip(dataset.iterate_episodes(indices), dataset.storage.get_episode_metadata(indices)):
        if _METADATA_KEY not in meta:
            raise ValueError(f"dataset {dataset.id!r}: episode {episode.id} was not written by "
                             "pam_gym.recording_minari.export_minari (it has no recording metadata)")
        infos, obs = episode.infos, episode.observations
        true = {name: infos[name] for name in _SIMULATED if name in infos}
        recordings.append(Recording(
            t=infos["t"], position_measured=obs[:, 0], velocity_measured=obs[:, 1], pressure_measured=obs[:, 2],
            reference=obs[:, 3], action=infos["action"], action_applied=infos["action_applied"], **true,
            extras=dict(infos.get("extras", {})), extra_units=json.loads(meta["extra_units"]),
            metadata=json.loads(meta[_METADATA_KEY])))
    return recordings
