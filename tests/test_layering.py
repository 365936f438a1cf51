"""The layering of the code base, checked from the source: what may import what.

- No module of the running services reaches the offline lab (a package named `training`:
  `services/recognizer/training/`, `services/recognizer/perception/training/`), not even through
  an import inside a function: the service would otherwise carry the trainer's dependencies and
  break whenever the lab changes. Only the CLI frame (`services/cli.py`, which names the lab's
  subcommand module as a string) and the lab itself may.
- No service imports another service's package: what two services share (the wire contract,
  the frame layout, the lifecycle) is in `shared/`, and `shared/` imports no service. (The
  offline lab may use any package as a tool, e.g. the synthetic operator for its data.)

The walk is static (the AST of every module, function-level imports included) and transitive,
so a lazy import that only one code path takes is caught as well as a top-level one.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("services", "shared")
LAB = "training"  # a package of this name is offline-only


def module_files(root: Path) -> dict[str, Path]:
    """Dotted name -> file of every module of the project's packages under `root`."""
    found: dict[str, Path] = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def direct_imports(name: str, path: Path, known: Iterable[str]) -> set[str]:
    """The project modules `name` imports anywhere in its file (packages' parents included)."""
    known = set(known)
    is_package = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against this module's package
                package = name.split(".") if is_package else name.split(".")[:-1]
                package = package[: len(package) - (node.level - 1)]
                base = ".".join([*package, base] if base else package)
            targets = [base] + [f"{base}.{alias.name}" for alias in node.names]
        for target in targets:
            parts = target.split(".")
            for i in range(1, len(parts) + 1):  # importing a.b.c runs a, a.b and a.b.c
                prefix = ".".join(parts[:i])
                if prefix in known and prefix != name:
                    out.add(prefix)
    return out


def import_graph(files: dict[str, Path]) -> dict[str, set[str]]:
    return {name: direct_imports(name, path, files) for name, path in files.items()}


def reach(roots: Iterable[str], graph: dict[str, set[str]]) -> dict[str, list[str]]:
    """Every module reachable from `roots`, with one import chain that reaches it."""
    chains: dict[str, list[str]] = {r: [r] for r in roots}
    todo = list(chains)
    while todo:
        current = todo.pop()
        for dep in sorted(graph[current]):
            if dep not in chains:
                chains[dep] = [*chains[current], dep]
                todo.append(dep)
    return chains


def is_lab(name: str) -> bool:
    return LAB in name.split(".")


def runtime_modules(files: dict[str, Path]) -> list[str]:
    """Every module of the running services: all but the lab and the CLI frame."""
    return [n for n in files if not is_lab(n) and n != "services.cli"]


def lab_violations(root: Path) -> list[str]:
    files = module_files(root)
    graph = import_graph(files)
    bad = []
    for start in runtime_modules(files):
        for name, chain in reach([start], graph).items():
            if is_lab(name):
                bad.append(" -> ".join(chain))
                break
    return bad


def test_no_running_service_imports_the_training_lab() -> None:
    files = module_files(ROOT)
    runtime = runtime_modules(files)
    # the walk covers what it must: the services' entry points and the lab both exist
    for name in (
        "services.recognizer.service",
        "services.recognizer.streaming",
        "services.recognizer.model",
        "services.recognizer.checkpoint",
        "services.recognizer.perception.perceiver",
        "services.operator_side.service",
        "services.robot_side.service",
        "shared.service",
    ):
        assert name in runtime, name
    assert any(is_lab(n) for n in files)
    assert lab_violations(ROOT) == []


#: the services' packages: each may import its own and shared, never another's
SERVICES = ("services.operator_side", "services.recognizer", "services.robot_side", "services.recorder")


def crossing_violations(root: Path) -> list[str]:
    """Import chains from one service's package (or shared/) into another service's package."""
    files = module_files(root)
    graph = import_graph(files)
    bad = []
    for start in files:
        own = next((p for p in SERVICES if start == p or start.startswith(p + ".")), None)
        if (own is None and not start.startswith("shared")) or is_lab(start):
            continue  # the CLI frame, the demo, the router compose the services; the lab is offline
        for name, chain in reach([start], graph).items():
            other = next((p for p in SERVICES if name == p or name.startswith(p + ".")), None)
            if other is not None and other != own:
                bad.append(" -> ".join(chain))
                break
    return bad


def test_no_service_imports_another_services_package() -> None:
    files = module_files(ROOT)
    assert "shared.layout" in files and "services.operator_side.console.server" in files
    assert crossing_violations(ROOT) == []


def test_the_walk_finds_a_crossing(tmp_path: Path) -> None:
    _tree(tmp_path, ["services/recognizer", "services/operator_side"], {"services/recognizer/layout.py": ""})
    _write(tmp_path, "services/operator_side/console.py", "def f():\n    import shared.helper\n")
    _write(tmp_path, "shared/helper.py", "from services.recognizer import layout\n")
    bad = crossing_violations(tmp_path)
    assert "services.operator_side.console -> shared.helper -> services.recognizer" in bad
    assert any(chain.startswith("shared.helper -> ") for chain in bad)


def _write(root: Path, rel: str, text: str) -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")


def _tree(root: Path, packages: list[str], files: dict[str, str]) -> None:
    """A project tree under `root`: services/ and shared/, the `packages` (empty __init__.py) and `files`."""
    for package in ["services", "shared", *packages]:
        _write(root, f"{package}/__init__.py", "")
    for rel, text in files.items():
        _write(root, rel, text)


@pytest.mark.parametrize(
    "body",
    [
        "from services.app import helper\n",  # through another runtime module
        "def f():\n    from services.app.training import train\n",  # a lazy import
        "from .training import train\n",  # a relative one
    ],
)
def test_the_walk_finds_a_lab_import(tmp_path: Path, body: str) -> None:
    _tree(
        tmp_path,
        ["services/app", "services/app/training"],
        {"services/app/training/train.py": "import shared\n"},
    )
    _write(tmp_path, "services/app/helper.py", "import services.app.training.train\n")
    _write(tmp_path, "services/app/service.py", body)
    bad = lab_violations(tmp_path)
    assert any(chain.startswith("services.app.service -> ") for chain in bad), bad
    _write(tmp_path, "services/app/service.py", "import shared\n")
    _write(tmp_path, "services/app/helper.py", "import shared\n")
    assert lab_violations(tmp_path) == []
