"""The layout's rules: dependencies run one way (tasks <- datasets <- policy <- eval), only the plugin module
gathers policy and eval, benchmarks and tests import no private names, and the results document is generated
from the committed results."""

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
LAYERS = {  # package -> the packages of ours it may import
    "stirfry_tasks": set(),
    "stirfry_datasets": {"stirfry_tasks"},
    "stirfry_policy": {"stirfry_tasks", "stirfry_datasets"},
    "stirfry_eval": {"stirfry_tasks", "stirfry_datasets", "stirfry_policy"},
    "lerobot_policy_stirfry": {"stirfry_policy", "stirfry_eval"},
}
FOLDERS = {"stirfry_tasks": "stirfry_tasks", "stirfry_datasets": "datasets/stirfry_datasets",
           "stirfry_policy": "policies/stirfry_policy", "stirfry_eval": "eval/stirfry_eval",
           "lerobot_policy_stirfry": "eval/lerobot_policy_stirfry"}


def imports(path: Path) -> list[tuple[str, list[str]]]:
    """(module, names) of every absolute import in a file, at any depth (lazy imports count too)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.module, [a.name for a in node.names]))
    return out


@pytest.mark.parametrize("package", list(LAYERS))
def test_dependencies_run_one_way(package):
    ours = set(LAYERS)
    wrong = []
    for path in (ROOT / FOLDERS[package]).rglob("*.py"):
        for module, _ in imports(path):
            top = module.split(".")[0]
            if top in ours and top != package and top not in LAYERS[package]:
                wrong.append(f"{path.relative_to(ROOT)} imports {module}")
    assert not wrong, "against the one-way layout (tasks <- datasets <- policy <- eval):\n" + "\n".join(wrong)


@pytest.mark.parametrize("folder", ["benchmarks", "tests"])
def test_benchmarks_and_tests_use_public_names(folder):
    private = []
    for path in (ROOT / folder).glob("*.py"):
        for module, names in imports(path):
            if module.split(".")[0] in LAYERS:
                private += [f"{path.name}: {module}.{n}" for n in names if n.startswith("_")]
                private += [f"{path.name}: {module}" for part in module.split(".") if part.startswith("_")]
    assert not private, private


BENCHMARKS = sorted(p.stem for p in (ROOT / "benchmarks").glob("*.py"))


@pytest.fixture
def benchmark_import(monkeypatch):
    """Imports benchmarks/NAME.py as `python benchmarks/NAME.py` imports its siblings (by their own names), in this
    process; the benchmark modules are forgotten when the test ends."""
    import importlib

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    absent = [name for name in BENCHMARKS if name not in sys.modules]
    yield importlib.import_module
    for name in absent:
        sys.modules.pop(name, None)


def test_the_results_document_is_generated_from_the_committed_results(benchmark_import, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["make_results.py", "--check"])
    assert benchmark_import("make_results").main() == 0, capsys.readouterr().err


def test_the_readme_is_a_users_guide_of_about_200_lines():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 200


def test_every_benchmark_imports(benchmark_import):
    """A benchmark is run rarely (gpu_check only where a GPU is lent): its module must at least import."""
    for name in BENCHMARKS:
        benchmark_import(name)
