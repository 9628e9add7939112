"""The house rules `lint-imports` cannot see (docs/architecture.md, "Import contract").

import-linter checks which *modules* import which; these scans check two things it has no
contract for: a private name (``_x``) is never imported across domains (a domain is one package
under ``services/``, or one of ``api``, ``workers``, ``cli``), and no module under ``services/``
is over 700 lines nor any function over 100. Both read the AST only (fast, nothing imported).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
APP = ("services", "api", "workers", "cli")
MAX_MODULE_LINES = 700
MAX_FUNCTION_LINES = 100

# (importing file, imported name) -> why it is still allowed. Remove an entry with its cause.
PRIVATE_IMPORTS_ALLOWED: dict[tuple[str, str], str] = {}
# "services/x.py" or "services/x.py::function" -> why it may stay large for now, naming the
# part its owner moves out. Empty: every module and function keeps the limit.
SIZE_ALLOWED: dict[str, str] = {}


def _modules(*packages: str) -> list[Path]:
    return sorted(p for pkg in packages for p in (REPO / pkg).rglob("*.py"))


def _rel(path: Path) -> str:
    return str(path.relative_to(REPO))


def _domain(module: str) -> str:
    """``services.gae.pilots`` → ``services.gae``; ``api.deps`` → ``api``."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "services" else parts[0]


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def private_imports(path: Path, module: str | None = None) -> list[tuple[int, str]]:
    """(line, ``module.name``) of each private name imported from another domain.

    Both spellings: ``from pkg.mod import _name`` and ``from pkg import mod; mod._name``.
    ``module`` names the file's module when it is not under the repository.
    """
    here = _domain(module or _module_name(path))
    tree = ast.parse(path.read_text(), filename=str(path))
    aliases: dict[str, str] = {}  # local name -> module it stands for
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.asname:
                    aliases[a.asname] = a.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                aliases[a.asname or a.name] = f"{node.module}.{a.name}"
                private = a.name.startswith("_") and not a.name.startswith("__")
                if private and node.module.split(".")[0] in APP and _domain(node.module) != here:
                    found.append((node.lineno, f"{node.module}.{a.name}"))
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
        ):
            target = aliases[node.value.id]
            if target.split(".")[0] in APP and _domain(target) != here:
                found.append((node.lineno, f"{target}.{node.attr}"))
    return found


def test_the_private_scan_sees_both_spellings(tmp_path: Path) -> None:
    sample = tmp_path / "sample.py"
    sample.write_text(
        "from services.qa.agent import _a, b\nfrom services.gae.pilots import _own\n"
        "from services.memory import store\nx = store._c\n"
    )
    assert private_imports(sample, "services.gae.sample") == [
        (1, "services.qa.agent._a"),
        (4, "services.memory.store._c"),
    ]


@pytest.mark.parametrize("path", _modules(*APP), ids=_rel)
def test_no_private_name_crosses_a_domain(path: Path) -> None:
    rel = _rel(path)
    bad = [
        f"{rel}:{line} imports {name}"
        for line, name in private_imports(path)
        if (rel, name) not in PRIVATE_IMPORTS_ALLOWED
    ]
    assert not bad, f"make it public in its module (or move it): {bad}"


def oversized(path: Path) -> list[str]:
    """The module itself and each function that is over the limits, with their sizes."""
    src = path.read_text()
    rel = _rel(path)
    out = []
    lines = src.count("\n")
    if lines > MAX_MODULE_LINES and rel not in SIZE_ALLOWED:
        out.append(f"{rel}: {lines} lines > {MAX_MODULE_LINES}")
    for node in ast.walk(ast.parse(src, filename=rel)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            n = node.end_lineno - node.lineno + 1  # type: ignore[operator]
            if n > MAX_FUNCTION_LINES and f"{rel}::{node.name}" not in SIZE_ALLOWED:
                out.append(f"{rel}:{node.lineno} {node.name}: {n} lines > {MAX_FUNCTION_LINES}")
    return out


@pytest.mark.parametrize("path", _modules("services"), ids=_rel)
def test_modules_and_functions_stay_small(path: Path) -> None:
    assert not oversized(path), "split it by what it does (docs/architecture.md)"


# Packages that still read the settings themselves; their owners pass them in (issue 22).
GET_SETTINGS_ALLOWED = {
    "services/config.py": "defines it",
}


def _calls_get_settings(path: Path) -> list[int]:
    tree = ast.parse(path.read_text(), filename=str(path))
    return [
        node.lineno
        for node in ast.walk(tree)
        if isinstance(node, ast.Call)
        and getattr(node.func, "id", getattr(node.func, "attr", None)) == "get_settings"
    ]


@pytest.mark.parametrize("path", _modules("services"), ids=_rel)
def test_services_get_their_settings_from_the_edges(path: Path) -> None:
    rel = _rel(path)
    if any(rel == k or rel.startswith(k + "/") for k in GET_SETTINGS_ALLOWED):
        return
    lines = _calls_get_settings(path)
    assert not lines, f"{rel}:{lines} calls get_settings(): take a Settings argument instead"
