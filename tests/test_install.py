"""The light core and its extras: what a plain ``pip install pam-gym`` runs, what each extra brings,
and the one line a command gives at its start when an extra it needs is missing."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pam_gym import extras
from pam_gym.extras import EXTRAS, MissingExtraError, install_hint, missing, require
from pam_gym_cli.main import main

ROOT = Path(__file__).resolve().parents[1]
#: The heavy optional packages (distribution names) the core must not depend on.
HEAVY = ("torch", "stable-baselines3", "pygame", "matplotlib", "ray", "nidaqmx")

#: Runs in a fresh interpreter in which the extras cannot be imported (as if never installed): the core's
#: environments, controllers and harness, then ``python -m pam_gym --version``; prints what it measured.
_WITHOUT_EXTRAS = textwrap.dedent("""
    import importlib.abc, json, runpy, sys

    BLOCKED, tried = {blocked!r}, []

    class NotInstalled(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name.split(".")[0] in BLOCKED:
                tried.append(name)
                raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)

    sys.meta_path.insert(0, NotInstalled())
    import gymnasium as gym
    import pam_gym
    from controllers import PID, PIDDNN, SMC
    from pam_gym.evaluation import evaluate

    loaded_cli = sorted(m for m in sys.modules if m.startswith("pam_gym_cli"))
    env = gym.make("PAMPosition-v0", episode_seconds=0.5)
    itae = {{name: evaluate(policy, env, seed=0).metrics["itae"] for name, policy in
            (("PID", PID(kp=2.0, ki=6.0, kd=0.1)), ("SMC", SMC()), ("PID-DNN", PIDDNN.pretrained()))}}
    sys.argv = ["pam-gym", "--version"]
    try:
        runpy.run_module("pam_gym", run_name="__main__", alter_sys=True)
    except SystemExit as done:
        status = done.code
    print(json.dumps({{"itae": itae, "tried": tried, "loaded_cli": loaded_cli, "status": status}}))
""")


def test_the_core_runs_without_torch_sb3_pygame_or_matplotlib():
    """gym.make, the PID, the SMC, the shipped PID-DNN (its network in numpy) and the harness with every
    extra unimportable: the same metrics as here, bit for bit, no attempt to import one, and
    ``python -m pam_gym`` runs the command line, which ``import pam_gym`` never loads."""
    import gymnasium as gym

    from controllers import PID, PIDDNN, SMC
    from pam_gym.evaluation import evaluate

    script = _WITHOUT_EXTRAS.format(blocked=tuple(EXTRAS))
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    *printed, last = done.stdout.splitlines()
    report = json.loads(last)
    assert report["tried"] == [] and report["loaded_cli"] == []
    assert report["status"] == 0 and printed[-1].startswith("pam-gym ")
    env = gym.make("PAMPosition-v0", episode_seconds=0.5)
    here = {name: evaluate(policy, env, seed=0).metrics["itae"] for name, policy in
            (("PID", PID(kp=2.0, ki=6.0, kd=0.1)), ("SMC", SMC()), ("PID-DNN", PIDDNN.pretrained()))}
    assert report["itae"] == here
    assert len(set(here.values())) == 3  # three controllers, three results: each really ran


def _requirement_name(requirement: str) -> str:
    """The normalised distribution name of a PEP 508 requirement ("Stable_Baselines3>=2.3" -> "stable-baselines3")."""
    for stop in "<>=!~[; ":
        requirement = requirement.split(stop)[0]
    return re.sub(r"[-_.]+", "-", requirement.strip()).lower()


def test_the_core_dependencies_hold_no_heavy_package_and_each_extra_brings_its_own():
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = {_requirement_name(r) for r in project["dependencies"]}
    assert core.isdisjoint(HEAVY), core & set(HEAVY)
    extras = {name: {_requirement_name(r) for r in reqs} for name, reqs in project["optional-dependencies"].items()}
    for module, extra in EXTRAS.items():  # the extra that the one-line message names installs the module
        assert _requirement_name(module) in extras[extra], (module, extra)
    # the README's two commands (the Makefile's set-up) install what the benchmark and the tests import
    makefile = (ROOT / "Makefile").read_text()
    installed = makefile.split('-e ".[', 1)[1].split("]", 1)[0].split(",")
    assert {"dev", "rl", "render", "plot", "ray"} <= set(installed)
    assert "-c constraints.txt" in makefile and "torch==" in (ROOT / "constraints.txt").read_text()


def test_require_names_the_extra_and_keeps_a_dependency_error_of_its_own(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)  # also where an earlier test imported it
    with pytest.raises(MissingExtraError, match=r'^the plot needs matplotlib, which is not installed: '
                                                r'pip install "pam-gym\[plot\]"$'):
        require("matplotlib.figure", "the plot")
    assert missing("matplotlib", "the plot") == 'the plot needs matplotlib, which is not installed: ' \
                                                'pip install "pam-gym[plot]"'
    with pytest.raises(ValueError, match="module = 'numpy' is no optional dependency of pam-gym; allowed: torch"):
        install_hint("numpy")
    monkeypatch.delitem(sys.modules, "matplotlib")
    assert missing("matplotlib", "the plot") is None

    def broken(name):  # matplotlib is installed, one of its own dependencies is not
        raise ModuleNotFoundError("No module named 'kiwisolver'", name="kiwisolver")

    monkeypatch.setattr(extras.importlib, "import_module", broken)
    with pytest.raises(ModuleNotFoundError, match="kiwisolver") as raised:
        require("matplotlib.figure", "the plot")
    assert not isinstance(raised.value, MissingExtraError)


@pytest.mark.parametrize("argv, library_function, message", [
    (["bench"], "pam_experiment.run_benchmark",
     'drawing the figures needs matplotlib, which is not installed: pip install "pam-gym[plot]"; or pass --no-figures'),
    (["sweep"], "pam_experiment.sweep.sweep",
     'drawing the box plot needs matplotlib, which is not installed: pip install "pam-gym[plot]"; or pass --no-plot'),
    (["train-dnn"], "controllers.pid_dnn.pipeline.pipeline",
     'drawing the figures (Figs. 6 and 8) needs matplotlib, which is not installed: pip install "pam-gym[plot]"'),
])
def test_a_missing_extra_ends_the_command_at_once_with_one_line(argv, library_function, message, monkeypatch,
                                                                 capsys, tmp_path):
    """Without matplotlib the job never starts (its library function is not called) and says which extra to
    install; with the option that needs none it starts."""
    import importlib

    module_name, name = library_function.rsplit(".", 1)
    calls = []
    monkeypatch.setattr(importlib.import_module(module_name), name, lambda *a, **k: calls.append(a))
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert (out, err) == ("", f"pam-gym {argv[0]}: error: {message}\n")
    assert calls == []
    without = {"bench": ["--no-figures"], "sweep": ["--no-plot"], "train-dnn": None}[argv[0]]
    if without is not None:
        assert main(argv + without) == 0 and len(calls) == 1
