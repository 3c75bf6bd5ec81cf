"""The tree's layering, read from the source: who may import whom.

Above everything the command line (pam_gym_cli), then the experiments (pam_experiment), then the
controllers, then pam_gym; inside pam_gym, its parts in the order of :data:`PAM_GYM_LAYERS`. The
scripts of benchmarks/ use only public names, so that a refactoring of a module's internals
cannot break them unseen.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The parts of pam_gym (its modules and subpackages), lowest first. A part may import its own
#: modules and the parts of lower layers, never one of its own layer or above. "pam_gym" is the
#: package's front (pam_gym/__init__.py: the envs' registration and the public names).
PAM_GYM_LAYERS = (
    {"atomic", "jsonfile", "version"},
    {"physics"},
    {"signals", "recording"},
    {"task"},  # what both environments are: spaces, observation, reward, validation
    {"simulation", "hardware"},  # the plant stepped for the task; the bench's DAQ backends
    {"envs"},  # the simulated and the hardware environment
    {"pam_gym", "identification"},
    {"evaluation"},  # the harness, its metrics, tables, executors and sweeps
)


def imports(path: Path, root: Path = ROOT) -> list[tuple[str, list[str], int]]:
    """(module, names, line) of every import in a file, at any depth (lazy imports included);
    relative imports resolved against the file's package."""
    package = list(path.relative_to(root).with_suffix("").parts)[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(alias.name, [], node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                base = package[:len(package) - node.level + 1]
                module = ".".join([*base, module] if module else base)
            out.append((module, [alias.name for alias in node.names], node.lineno))
    return out


def python_files(folder: str) -> list[Path]:
    return sorted((ROOT / folder).rglob("*.py"))


def _part(module: str) -> str | None:
    """The part of pam_gym that ``module`` is in ("pam_gym" for the front), None outside pam_gym."""
    parts = module.split(".")
    if parts[0] != "pam_gym":
        return None
    return "pam_gym" if len(parts) == 1 or parts[1] == "__init__" else parts[1]


def _layer(part: str, where: str) -> int:
    for rank, layer in enumerate(PAM_GYM_LAYERS):
        if part in layer:
            return rank
    raise AssertionError(f"{where}: pam_gym.{part} is in no layer of PAM_GYM_LAYERS (tests/test_architecture.py): "
                         "add it where its imports put it")


def _never_imports(folder: str, forbidden: tuple[str, ...]) -> None:
    for path in python_files(folder):
        for module, _, line in imports(path):
            assert module.split(".")[0] not in forbidden, f"{path}:{line} imports {module}"


def test_pam_gym_never_imports_the_layers_above_it():
    _never_imports("pam_gym", ("controllers", "pam_experiment", "pam_gym_cli"))


def test_controllers_never_import_the_experiments_or_the_command_line():
    _never_imports("controllers", ("pam_experiment", "pam_gym_cli"))


def test_the_experiments_never_import_the_command_line():
    _never_imports("pam_experiment", ("pam_gym_cli",))


def upward_imports(root: Path) -> list[str]:
    """The imports of ``root/pam_gym`` that go up or across its layers, one line each."""
    wrong = []
    for path in sorted((root / "pam_gym").rglob("*.py")):
        me = _part(".".join(path.relative_to(root).with_suffix("").parts))
        for module, _, line in imports(path, root):
            theirs = _part(module)
            if theirs is None or theirs == me:
                continue
            if _layer(theirs, f"{path}:{line}") >= _layer(me, str(path)):
                wrong.append(f"{path}:{line} imports {module}: pam_gym.{me} may import only the layers below its own")
    return wrong


def test_pam_gym_imports_only_down_its_layers():
    wrong = upward_imports(ROOT)
    assert not wrong, "\n".join(wrong)


def test_the_layer_check_refuses_imports_up_and_across(tmp_path):
    """The check itself, on a small tree: physics importing the envs (up) and the simulation
    importing the hardware (across one layer) are refused, relative imports included."""
    package = tmp_path / "pam_gym"
    (package / "physics").mkdir(parents=True)
    (package / "physics" / "plant.py").write_text("from ..envs import spaces\nfrom pam_gym.jsonfile import read\n")
    (package / "simulation.py").write_text("import pam_gym.hardware.backend\nfrom pam_gym.physics import plant\n")
    wrong = upward_imports(tmp_path)
    assert [line.split(": ", 1)[0].rsplit("/", 2)[-2:] for line in wrong] == [
        ["physics", "plant.py:1 imports pam_gym.envs"], ["pam_gym", "simulation.py:1 imports pam_gym.hardware.backend"]]


def test_benchmark_scripts_use_only_public_names():
    for path in python_files("benchmarks"):
        for module, names, line in imports(path):
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            assert not private, f"{path}:{line} imports private {private} from {module}"
            assert not any(part.startswith("_") and part != "__future__" for part in module.split(".")), \
                f"{path}:{line} imports the private module {module}"
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                    and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))):
                raise AssertionError(f"{path}:{node.lineno} reads {ast.unparse(node)}")
