"""The layers point one way (README, "Layout"): every import of every module of sarl, read from the source
(inside functions too), against the rule, and no import cycle anywhere."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
#: Bottom to top: a module imports its own layer or a lower one, never a higher one.
LAYERS = ("schemas", "services", "deploy", "sarl")


def _modules() -> dict[str, Path]:
    found = {}
    for layer in LAYERS:
        for path in (ROOT / layer).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def _imported(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of sarl that module `name` imports, with the packages their import runs first."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()

    def add(target: str) -> None:
        """The module named, and the packages its import runs first (a and a.b for a.b.c) unless they are
        the importer's own, which are running already. A module that names its own package (`from a
        import b` inside a) depends on it: with an `a/__init__.py` that imports it, that is a cycle."""
        if target in modules and target != name:
            out.add(target)
        parts = target.split(".")
        for i in range(1, len(parts)):
            prefix = ".".join(parts[:i])
            if prefix in modules and prefix != name and not name.startswith(prefix + "."):
                out.add(prefix)

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):  # an import under `if TYPE_CHECKING:` counts too: a cycle is
            if isinstance(child, ast.Import):  # one for whoever reads the code, run or not
                for alias in child.names:
                    add(alias.name)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    base = ".".join([*package.split(".")[: len(package.split(".")) - child.level + 1], base]).strip(".")
                add(base)
                for alias in child.names:
                    if f"{base}.{alias.name}" in modules:
                        add(f"{base}.{alias.name}")
            visit(child)

    visit(ast.parse(path.read_text(), str(path)))
    return out


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imported(name, path, modules) for name, path in modules.items()}


def test_the_walk_sees_the_imports_it_must(graph):
    assert "services.runtime" in graph["services.agent.service"]
    assert "schemas.topology" in graph["services.runtime"]
    assert "deploy.supervisor" in graph["sarl.supervised_run"] and "sarl.supervised_run" in graph["sarl.demo"]
    assert len(graph) > 100


def test_the_lifelong_models_import_no_session_loop(graph):
    """The models (PG-ELLA's and LPG-FTW's bases, the zero-shot map) sit below the session loops that feed
    them: they import neither loop nor the base the loops share."""
    loops = {"services.learner.pg_ella", "services.learner.lpg_ftw", "services.learner.lifelong_pg"}
    for model in ("services.learner.pg_ella_basis", "services.learner.lpg_ftw_basis", "services.learner.descriptors"):
        assert not graph[model] & loops, (model, graph[model] & loops)


def test_no_module_imports_a_higher_layer(graph):
    upward = [
        f"{name} imports {dep}"
        for name, deps in graph.items()
        for dep in deps
        if LAYERS.index(dep.split(".")[0]) > LAYERS.index(name.split(".")[0])
    ]
    assert not upward, "imports against the layers (schemas < services < deploy < sarl):\n" + "\n".join(upward)


def test_the_shared_services_modules_import_no_service(graph):
    """`services/*.py` (runtime, session, inbox, policies, ...) sit below the five services' packages."""
    packages = {
        n for n in graph if n.count(".") == 1 and n.startswith("services.") and (ROOT / "services" / n[9:]).is_dir()
    }
    shared = [n for n in graph if n.count(".") == 1 and n.startswith("services.") and n not in packages]
    wrong = [
        f"{n} imports {d}" for n in shared for d in graph[n] if any(d == p or d.startswith(p + ".") for p in packages)
    ]
    assert shared and not wrong, "\n".join(wrong)


def test_only_the_command_line_imports_the_command_line(graph):
    wrong = [
        f"{n} imports {d}"
        for n, deps in graph.items()
        for d in deps
        if d.startswith("sarl.cli") and not n.startswith("sarl.cli")
    ]
    assert not wrong, "\n".join(wrong)


def test_there_is_no_import_cycle(graph):
    state: dict[str, int] = {}  # 1 on the path, 2 done
    path: list[str] = []
    cycles: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        path.append(node)
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == 1:
                cycles.append(" -> ".join([*path[path.index(dep) :], dep]))
            elif dep not in state:
                visit(dep)
        path.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


#: What a unit test must not touch (README, "Tests"): a process, a zenoh session or the supervisor.
NOT_IN_A_UNIT_TEST = ("subprocess", "multiprocessing", "zenoh.open", "open_session", "Supervisor(", "services_net",
                      "spawn(", "ServiceRuntime(")  # fmt: skip


def test_unit_tests_start_no_process_and_open_no_session():
    wrong = [
        f"{path.relative_to(ROOT)}: {word}"
        for path in sorted((ROOT / "tests" / "unit").glob("test_*.py"))
        if path.name != "test_layers.py"
        for word in NOT_IN_A_UNIT_TEST
        if word in path.read_text()
    ]
    assert not wrong, "\n".join(wrong)


def test_no_test_file_imports_another_test_file():
    wrong = [
        f"{path.relative_to(ROOT)} imports {node.module}"
        for path in sorted((ROOT / "tests").rglob("test_*.py"))
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.ImportFrom) and node.module and ".test_" in f".{node.module}"
    ]
    assert not wrong, "test files share helpers through tests/helpers.py:\n" + "\n".join(wrong)
