"""The tree's layering, read from the source: who may import whom.

Above everything the command line (pam_gym_cli), then the experiments (pam_experiment), then the
controllers, then pam_gym; inside pam_gym, its parts in the order of :data:`PAM_GYM_LAYERS`. The
scripts of benchmarks/ use only public names, so that a refactoring of a module's internals
cannot break them unseen.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The parts of pam_gym (its modules and subpackages), lowest first. A part may import its own
#: modules and the parts of lower layers, never one of its own layer or above. "pam_gym" is the
#: package's front (pam_gym/__init__.py: the envs' registration and the public names).
PAM_GYM_LAYERS = (
    {"atomic", "jsonfile", "version", "extras", "progress"},
    {"physics", "plotting"},
    {"signals", "recording"},
    {"task"},  # what both environments are: spaces, observation, reward, validation
    {"simulation", "hardware"},  # the plant stepped for the task; the bench's DAQ backends
    {"envs"},  # the simulated and the hardware environment
    {"pam_gym", "identification", "recording_minari"},  # consumers of recordings (recording_minari: the extra)
    {"evaluation"},  # the harness, its metrics, tables, executors and sweeps
)


@functools.lru_cache(maxsize=None)
def _tree(path: Path) -> ast.Module:
    """The parsed file (once per run: every check here reads the same files)."""
    return ast.parse(path.read_text())


def imports(path: Path, root: Path = ROOT) -> list[tuple[str, list[str], int]]:
    """(module, names, line) of every import in a file, at any depth (lazy imports included);
    relative imports resolved against the file's package."""
    package = list(path.relative_to(root).with_suffix("").parts)[:-1]
    out = []
    for node in ast.walk(_tree(path)):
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


#: The library's packages (benchmarks/ and tests/ are scripts and checks over them).
LIBRARY = ("pam_gym", "controllers", "pam_experiment", "pam_gym_cli")
#: ``python -m pam_gym`` runs the command line: pam_gym/__main__.py is executed for ``-m``, never imported with
#: the package, so it is the one file of pam_gym that may import the CLI (``import pam_gym`` still loads none of it:
#: tests/test_install.py checks).
ENTRY_MODULE = ROOT / "pam_gym" / "__main__.py"


def _never_imports(folder: str, forbidden: tuple[str, ...], allowed: dict[Path, str] | None = None) -> None:
    """No file under ``folder`` imports a package of ``forbidden``, but each file of ``allowed`` its one module."""
    allowed = allowed or {}
    for path in python_files(folder):
        for module, _, line in imports(path):
            if allowed.get(path) == module:
                continue
            assert module.split(".")[0] not in forbidden, f"{path}:{line} imports {module}"


def test_pam_gym_never_imports_the_layers_above_it():
    _never_imports("pam_gym", ("controllers", "pam_experiment", "pam_gym_cli"), {ENTRY_MODULE: "pam_gym_cli.main"})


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


def _pyplot_and_backend_switches(tree: ast.Module) -> list[str]:
    """The lines that import pyplot or call ``matplotlib.use`` (under any name the file imports it by)."""
    nodes = list(ast.walk(tree))
    found, modules, functions = [], set(), set()  # the names bound to matplotlib, and to matplotlib.use
    for node in nodes:
        if isinstance(node, ast.Import):
            modules |= {alias.asname if alias.asname and alias.name == "matplotlib" else "matplotlib"
                        for alias in node.names if alias.name.split(".")[0] == "matplotlib"}
            found += [f"{node.lineno} imports pyplot" for alias in node.names if alias.name == "matplotlib.pyplot"]
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("matplotlib"):
            functions |= {alias.asname or alias.name for alias in node.names
                          if alias.name == "use" and node.module == "matplotlib"}
            if node.module == "matplotlib.pyplot" or any(alias.name == "pyplot" for alias in node.names):
                found.append(f"{node.lineno} imports pyplot")
    found += [f"{node.lineno} calls matplotlib.use" for node in nodes if isinstance(node, ast.Call) and (
        (isinstance(node.func, ast.Attribute) and node.func.attr == "use" and isinstance(node.func.value, ast.Name)
         and node.func.value.id in modules) or (isinstance(node.func, ast.Name) and node.func.id in functions))]
    return found


def test_the_library_draws_without_pyplot_or_a_backend_switch():
    """Figures are ``Figure`` objects on their own Agg canvas (pam_gym.plotting): no library module calls
    ``matplotlib.use`` (it would switch a user's backend) or imports pyplot (its global figure manager)."""
    wrong = [f"{path}:{line}" for package in LIBRARY for path in python_files(package)
             for line in _pyplot_and_backend_switches(_tree(path))]
    assert not wrong, "\n".join(wrong)


def test_the_backend_check_finds_every_spelling():
    spellings = ["import matplotlib\nmatplotlib.use('Agg')", "import matplotlib as mpl\nmpl.use('Agg')",
                 "from matplotlib import use as u\nu('Agg')"]
    assert [_pyplot_and_backend_switches(ast.parse(code)) for code in spellings] == [["2 calls matplotlib.use"]] * 3
    pyplots = ["import matplotlib.pyplot as plt", "from matplotlib import pyplot", "from matplotlib.pyplot import plot"]
    assert [_pyplot_and_backend_switches(ast.parse(code)) for code in pyplots] == [["1 imports pyplot"]] * 3
    assert _pyplot_and_backend_switches(ast.parse("import numpy as np\nnp.use(1)\nuse(2)")) == []
