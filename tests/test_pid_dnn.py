"""The dynamic neural network and the PID-DNN (issue 8): data, model files, training, controller."""

import json

import numpy as np
import pytest

from controllers import HAND_TUNED_GAINS, PID, PIDDNN
from controllers.pid_dnn.data import (interval_steps, lowpass_zero_phase, split_blocks,
                                      training_arrays, record_excitation)
from controllers.pid_dnn.model import DNN, ModelFileError
from pam_gym import PAMParams, PAMPositionEnv, PAMPositionVectorEnv, Sensing
from pam_gym.evaluation import Scenario, evaluate, run_scenarios
from pam_gym.signals.excitations import APRBS

INTERVAL = 0.02


@pytest.fixture(scope="module")
def recording():
    env = PAMPositionEnv(params=PAMParams.bench(), sensing=Sensing.bench(), reference="constant", episode_seconds=20.0)
    return record_excitation(APRBS(20.0, seed=4), env, seed=4, metadata={"name": "test"})


@pytest.fixture(scope="module")
def arrays(recording):
    return training_arrays([recording], INTERVAL, block_seconds=5.0, validation_every=3, validation_offset=1)


def test_recording_carries_measurements_actions_and_metadata(recording):
    assert recording.has_true_state
    assert recording.metadata["excitation"]["class"] == "APRBS"
    command = APRBS(20.0, seed=4).command(recording.t[:-1])
    np.testing.assert_allclose(recording.action[:-1], command, atol=1e-6)  # float32 action space
    assert np.ptp(recording.position_measured) > 0.05  # it moves over most of the stroke


def test_torch_and_numpy_give_the_same_outputs(arrays):
    from controllers.pid_dnn.training import torch_forward

    net = DNN.random(INTERVAL, seed=3, input_offset=arrays.inputs.mean(0), input_scale=arrays.inputs.std(0),
                     output_offset=0.3, output_scale=2.0)
    x = arrays.inputs[:500]
    np.testing.assert_allclose(net.forward(x), torch_forward(net, x), rtol=1e-12, atol=1e-12)
    assert net.forward(x[7]) == pytest.approx(net.forward(x)[7], abs=1e-13)


def test_save_load_round_trip_and_errors(tmp_path):
    net = DNN.random(INTERVAL, seed=1, output_offset=0.5, output_scale=3.0)
    net.training = {"seed": 1, "epochs": 5}
    path = net.save(tmp_path / "n.json")
    back = DNN.load(path)
    for name in ("W1", "b1", "W2", "b2", "input_offset", "input_scale"):
        assert np.array_equal(getattr(back, name), getattr(net, name))
    assert back.interval == net.interval and back.training == net.training
    x = np.random.default_rng(0).normal(size=(10, 5))
    assert np.array_equal(back.forward(x), net.forward(x))

    data = json.loads(path.read_text())
    (tmp_path / "v.json").write_text(json.dumps({**data, "version": 99}))
    with pytest.raises(ModelFileError, match="version 99"):
        DNN.load(tmp_path / "v.json")
    (tmp_path / "s.json").write_text(json.dumps({**data, "W1": np.zeros((7, 4)).tolist()}))
    with pytest.raises(ModelFileError, match=r"W1 has shape \(7, 4\), expected \(7, 5\)"):
        DNN.load(tmp_path / "s.json")
    (tmp_path / "b.json").write_text(json.dumps({**data, "b2": [0.0, 1.0]}))
    with pytest.raises(ModelFileError, match="b2 has shape"):
        DNN.load(tmp_path / "b.json")
    (tmp_path / "f.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ModelFileError, match="not a network file"):
        DNN.load(tmp_path / "f.json")


def test_filter_is_zero_phase():
    from scipy import signal

    dt, f = 1e-3, 2.0
    t = np.arange(0, 10, dt)
    x = np.sin(2 * np.pi * f * t)
    mid = slice(2000, 8000)  # away from the edges

    def phase(y):  # y = a sin + b cos on the middle part: phase = atan2(b, a)
        basis = np.stack([np.sin(2 * np.pi * f * t[mid]), np.cos(2 * np.pi * f * t[mid])], axis=1)
        (a, b), *_ = np.linalg.lstsq(basis, y[mid], rcond=None)
        return np.arctan2(b, a), np.hypot(a, b)

    shift, gain = phase(lowpass_zero_phase(x, dt, cutoff=10.0))
    assert abs(shift) < 1e-6 and gain == pytest.approx(1.0, abs=1e-3)
    causal, _ = phase(signal.sosfilt(signal.butter(4, 10.0, fs=1 / dt, output="sos"), x))
    assert abs(causal) > 0.3  # a one-way filter of the same order lags by a third of a radian here
    noisy = x + 0.2 * np.random.default_rng(0).normal(size=t.size)
    assert np.std(lowpass_zero_phase(noisy, dt, 10.0)[mid] - x[mid]) < 0.05
    with pytest.raises(ValueError, match="cutoff = 600"):
        lowpass_zero_phase(x, dt, cutoff=600.0)


def test_split_is_by_time_blocks(arrays):
    info = arrays.info
    m, dt = info["interval_steps"], info["dt"]
    guard = info["guard_seconds"]
    block = info["block_seconds"]
    valid = arrays.validation & (arrays.block >= 0)
    train = (~arrays.validation) & (arrays.block >= 0)
    assert valid.sum() > 0 and train.sum() > 0
    # the recording span every sample reads: from its u(k-2) interval to the end of its interval, plus the guard
    first = arrays.time - 2 * m * dt - guard + 1e-9  # (rounding: a window may start exactly on an edge)
    last = arrays.time + m * dt + guard - 1e-9
    v_blocks = set(np.unique(arrays.block[valid]))
    for lo, hi in zip(first[train], last[train]):
        touched = set(range(int(np.floor(max(lo, 0) / block)), int(np.floor(hi / block)) + 1))
        assert not touched & v_blocks
    for lo, hi, b in zip(first[valid], last[valid], arrays.block[valid]):
        assert np.floor(max(lo, 0) / block) == b == np.floor(hi / block)
    b, v = split_blocks(np.array([0.0, 4.9, 5.0, 14.9, 15.0]), 5.0, 3, 1)
    assert b.tolist() == [0, 0, 1, 2, 3] and v.tolist() == [False, False, True, False, False]


def test_interval_must_be_a_multiple_of_dt():
    assert interval_steps(0.02, 1e-3) == 20
    with pytest.raises(ValueError, match="not a whole multiple"):
        interval_steps(0.0205, 1e-3)
    policy = PIDDNN(DNN.zeros(0.0025), **HAND_TUNED_GAINS)
    with pytest.raises(ValueError, match="2.5 ms is not a whole multiple of .* 1 ms"):
        policy.attach(PAMPositionEnv())


def test_zero_network_equals_the_pid_bit_for_bit():
    scenarios = [Scenario(f"m{m}", "trapezoid", PAMParams.bench(mass=m), duration=3.0, sensing=Sensing.bench())
                 for m in (3.0, 7.0)]
    _, a = run_scenarios(PID(kp=[2.0, 9.0], ki=[6.0, 60.0], kd=[0.1, 0.3]), scenarios)
    _, b = run_scenarios(PIDDNN(DNN.zeros(INTERVAL), kp=[2.0, 9.0], ki=[6.0, 60.0], kd=[0.1, 0.3]), scenarios)
    for s in scenarios:
        assert np.array_equal(a[s.name].recording.action, b[s.name].recording.action)
        assert np.array_equal(a[s.name].recording.position, b[s.name].recording.position)


def _obs(n, position_mm, reference_mm):
    from pam_gym.task import OBSERVATION

    obs = np.zeros((n, OBSERVATION.size))
    obs[:, OBSERVATION.index("position")] = np.asarray(position_mm) * 1e-3 / 0.1
    obs[:, OBSERVATION.index("reference")] = np.asarray(reference_mm) * 1e-3 / 0.1
    obs[:, OBSERVATION.index("error")] = (np.asarray(reference_mm) - np.asarray(position_mm)) * 1e-3 / 0.01
    return obs


def test_memory_is_per_member_and_episode_start_resets():
    net = DNN.random(0.003, seed=2, output_scale=2.0)
    steps = [(_obs(2, [10.0, 50.0], [12.0, 48.0]), None), (_obs(2, [11.0, 49.0], [12.5, 48.0]), None),
             (_obs(2, [12.0, 48.5], [13.0, 47.0]), None), (_obs(2, [12.5, 48.0], [13.0, 46.0]), None)]
    both = PIDDNN(net, **HAND_TUNED_GAINS, dt=1e-3)
    alone = [PIDDNN(net, **HAND_TUNED_GAINS, dt=1e-3) for _ in range(2)]
    for obs, _ in steps:
        u, _ = both.predict(obs)
        for i in range(2):
            ui, _ = alone[i].predict(obs[i])
            assert ui[0] == u[i, 0]
    # resetting member 1 makes it behave as a fresh controller; member 0 continues
    fresh = PIDDNN(net, **HAND_TUNED_GAINS, dt=1e-3)
    u, _ = both.predict(steps[0][0], episode_start=np.array([False, True]))
    u0, _ = alone[0].predict(steps[0][0][0])
    uf, _ = fresh.predict(steps[0][0][1])
    assert u[0, 0] == u0[0] and u[1, 0] == uf[0]


def test_online_adaptation_changes_the_weights_per_member_and_resets():
    net = DNN.random(0.002, seed=5, output_scale=2.0)
    pol = PIDDNN(net, kp=2.0, ki=0.0, kd=0.0, eta=[0.0, 1e-2], dt=1e-3)
    for _ in range(5):
        pol.predict(_obs(2, [10.0, 10.0], [15.0, 15.0]))
    assert np.array_equal(pol.W1[0], net.W1) and not np.array_equal(pol.W1[1], net.W1)
    # u_PID > 0 pushes the network's output up (feedback-error learning)
    z = (np.array([0.0, 0.0, 15.0, 10.0, 10.0]) - net.input_offset) / net.input_scale
    h = 1 / (1 + np.exp(-(pol.W1[1] @ z + pol.b1[1])))
    assert pol.W2[1] @ h + pol.b2[1] > net.W2[0] @ (1 / (1 + np.exp(-(net.W1 @ z + net.b1)))) + net.b2[0]
    pol.predict(_obs(2, [10.0, 10.0], [15.0, 15.0]), episode_start=np.array([True, True]))
    assert not np.array_equal(pol.W1[1], net.W1)  # adapted again on this step, from the trained weights
    assert np.abs(pol.W1[1] - net.W1).max() < 1e-2


def test_short_training_reduces_the_validation_error(arrays):
    from controllers.pid_dnn.training import train_dnn

    res = train_dnn(arrays, epochs=300, record_every=50, progress=False, seed=0)
    assert res.report["validation"]["rms_error_mm2"] < 0.8 * res.report["initial_validation"]["rms_error_mm2"]
    assert res.history_parameters.shape == (len(res.history_epochs), res.network.num_parameters)
    assert res.history_valid_mse[-1] < res.history_valid_mse[0]
    again = train_dnn(arrays, epochs=300, record_every=50, progress=False, seed=0)
    assert np.array_equal(again.network.W1, res.network.W1)  # same seed, same bits


def test_pretrained_runs_on_scalar_and_vector_envs():
    policy = PIDDNN.pretrained()
    scalar = evaluate(policy, PAMPositionEnv(params=PAMParams.bench(), sensing=Sensing.bench(), reference="sine",
                                             episode_seconds=4.0), seed=0)
    vector = evaluate(PIDDNN.pretrained(), PAMPositionVectorEnv(num_envs=3, params=PAMParams.bench(),
                                                                sensing=Sensing.bench(), reference="sine",
                                                                episode_seconds=4.0), seed=0)
    assert np.isfinite(scalar.metrics["itae"]) and scalar.metrics["max_error_mm"] < 10.0
    assert vector.recording.num_members == 3
    assert np.allclose(vector.recording.position[0], scalar.recording.position, atol=1e-12)
    with pytest.raises(ValueError, match="no pretrained PID-DNN named 'nope'"):
        PIDDNN.pretrained("nope")


@pytest.mark.parametrize("variant, compensate", [("default", False), ("compensated", True)])
def test_a_short_regeneration_lands_near_the_shipped_network(variant, compensate):
    """Each shipped network's recipe (bench preset, APRBS, 100 ms, seed 0, the dead band in the
    loop or jumped), shortened to one 60 s recording of a seed the shipped data did not use and
    2,000 epochs, gives a network close to the shipped one: outputs that correlate above 0.85
    (measured 0.905 and 0.914) and a validation RMS error within 1.3x of the shipped network's on
    the same held-out blocks (measured 1.53 against 1.31 mm^2, and 1.57 against 1.34), both far
    below the target's spread (1.96 mm^2)."""
    from controllers.pid_dnn.data import record_excitation, training_arrays
    from controllers.pid_dnn.training import errors, train_dnn

    shipped = PIDDNN.pretrained(variant).network
    env = PAMPositionEnv(params=PAMParams.bench(), sensing=Sensing.bench(), episode_seconds=60.0,
                         compensate_deadband=compensate)
    data = training_arrays([record_excitation(APRBS(60.0, seed=11), env, seed=11)], 0.1)
    short = train_dnn(data, epochs=2000, seed=0, progress=False).network
    inputs = np.concatenate([data.train()[0], data.valid()[0]])
    targets = np.concatenate([data.train()[1], data.valid()[1]])
    assert np.corrcoef(short.forward(inputs).ravel(), shipped.forward(inputs).ravel())[0, 1] > 0.85
    held_out = data.valid()
    short_rms, shipped_rms = errors(short, *held_out)["rms_error_mm2"], errors(shipped, *held_out)["rms_error_mm2"]
    assert short_rms < 1.3 * shipped_rms < 0.9 * np.std(targets)


def test_each_shipped_variant_was_tuned_on_its_valve():
    """The gains files say on which valve their tuning ran: the default with the dead band in the
    loop, "compensated" (PID-DNN and PSO-PID alike) with it jumped."""
    import json

    from controllers.pid_dnn import PRETRAINED_DIR

    for name, compensate in (("default_gains", False), ("pso_pid_gains", False), ("compensated_gains", True),
                             ("pso_pid_compensated_gains", True)):
        scenarios = json.loads((PRETRAINED_DIR / f"{name}.json").read_text())["tuning"]["scenarios"]
        assert [s.get("compensate_deadband", False) for s in scenarios] == [compensate] * 3, name
    with pytest.raises(ValueError, match=r"shipped: \['compensated', 'default'\]"):
        PIDDNN.pretrained("nope")


@pytest.mark.parametrize("variant, compensate", [("default", False), ("compensated", True)])
def test_each_shipped_variant_refuses_the_other_valve(variant, compensate):
    """A shipped variant runs on the valve its gains were tuned on (the environment's
    compensate_deadband) and refuses the other, naming the variant that fits; a PIDDNN built
    from its parts has no such record and runs on either."""
    policy = PIDDNN.pretrained(variant)
    assert policy.variant == variant and policy.tuned_compensate_deadband is compensate
    policy.attach(PAMPositionEnv(compensate_deadband=compensate))
    other = "default" if compensate else "compensated"
    message = (rf"PIDDNN.pretrained\('{variant}'\) was tuned with compensate_deadband={compensate}; this "
               rf"environment has compensate_deadband={not compensate}: use PIDDNN.pretrained\('{other}'\)")
    with pytest.raises(ValueError, match=message):
        policy.attach(PAMPositionVectorEnv(num_envs=2, compensate_deadband=not compensate))
    PIDDNN(policy.network, kp=policy.kp).attach(PAMPositionEnv(compensate_deadband=not compensate))


def test_tuning_split_over_processes_gives_the_same_gains(tmp_path):
    """`pam-gym train-dnn --workers 2` tunes through controllers.pid_dnn.pipeline.tune(workers=2): bit for bit
    the gains of one process."""
    from controllers.pid_dnn.controller import PRETRAINED_DIR
    from controllers.pid_dnn.pipeline import tune

    kwargs = dict(swarm_size=4, iterations=2, duration=0.5, progress=0)
    one = tune(PRETRAINED_DIR / "default.json", tmp_path / "one.json", **kwargs)
    two = tune(PRETRAINED_DIR / "default.json", tmp_path / "two.json", workers=2, **kwargs)
    assert two.parameters == one.parameters and two.cost == one.cost


def test_the_comparison_takes_another_sine_for_its_sine_scenarios():
    from pam_gym.signals.references import Sine
    from controllers.pid_dnn.pipeline import evaluation_scenarios

    other = Sine(amplitude=0.035, frequency=0.03, offset=0.045)
    default, chosen = evaluation_scenarios((3.5,)), evaluation_scenarios((3.5,), sine=other)
    assert [s.name for s in chosen] == [s.name for s in default] == ["sine 3.5 kg", "trapezoid 3.5 kg"]
    assert chosen[0].reference is other and default[0].reference.frequency == 0.04
    assert repr(chosen[1].reference) == repr(default[1].reference)  # the trapezoid is the same


def test_a_damaged_gains_file_is_named_with_what_is_wrong(tmp_path):
    import json

    from controllers.pid_dnn.controller import PRETRAINED_DIR, read_gains

    shipped = json.loads((PRETRAINED_DIR / "default_gains.json").read_text())
    cases = {"cut": (PRETRAINED_DIR / "default_gains.json").read_text()[:50],
             "text": json.dumps({**shipped, "parameters": {"kp": "2.0"}}),
             "none": json.dumps({k: v for k, v in shipped.items() if k != "parameters"}),
             "fixed": json.dumps({**shipped, "fixed": [1]}),
             "pid": json.dumps({**shipped, "format": "pam-gym PID gains"})}
    messages = {"cut": "is not a PID-DNN gains file: not JSON (", "text": "'parameters' must be an object of finite "
                "numbers", "none": "'parameters' must be an object", "fixed": "'fixed' must be an object",
                "pid": "is not a PID-DNN gains file: format 'pam-gym PID gains'"}
    for name, text in cases.items():
        (tmp_path / f"{name}.json").write_text(text)
        with pytest.raises(ValueError) as caught:
            read_gains(tmp_path / f"{name}.json")
        assert str(caught.value).startswith(str(tmp_path / f"{name}.json")) and messages[name] in str(caught.value)
    assert read_gains(PRETRAINED_DIR / "pso_pid_gains.json", "PID")["parameters"].keys() == {"kp", "ki", "kd"}
