"""The dependency rule of DESIGN.md 4 as a test: no import runs upward, not even inside a function body.

Every ``import``/``from ... import`` anywhere in a module of the three packages (module level, function
bodies, ``TYPE_CHECKING`` blocks) is read with :mod:`ast` and its target's layer compared with the importer's.
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("trolley_env", "baselines", "agents")
#: Layers from the bottom up; a module may import its own layer and those below. Longest prefix wins.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("trolley_env", "trolley_env.strict", "trolley_env.files", "trolley_env.compiled", "trolley_env.model", "trolley_env.config"),
    ("trolley_env.scenarios", "trolley_env.halls", "trolley_env.tracking", "trolley_env.velocity", "trolley_env.randomization",
     "trolley_env.planning", "trolley_env.observation", "trolley_env.actions"),
    ("trolley_env.safety",),
    ("trolley_env.backends",),
    ("trolley_env.real",),
    ("trolley_env.env", "trolley_env.outcome"),
    ("trolley_env.wrappers", "trolley_env.factory", "trolley_env.residual"),
    ("trolley_env.evaluation",),
    ("baselines", "agents"),
)
#: Packages of one layer that must not import each other (the two policy kinds).
PEERS = ("baselines", "agents")


def layer(module: str) -> tuple[int, str] | None:
    """(layer index, the prefix that matched) of a project module; None for a third-party one."""
    best: tuple[int, str] | None = None
    for index, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and (best is None or len(prefix) > len(best[1])):
                best = (index, prefix)
    return best


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported module) of every import statement in ``path``, wherever it stands."""
    name = module_name(path)
    return imports_of(path.read_text(), name if path.name == "__init__.py" else name.rpartition(".")[0])


#: Calls that import the module their first argument names (a string literal is read; a computed name, as
#: in an entry point resolved from a config, is by design not a dependency of the caller).
DYNAMIC_IMPORTS = ("import_module", "__import__")


def imports_of(code: str, package: str) -> list[tuple[int, str]]:
    """(line, imported module) of every import in ``code`` of a module in ``package``: ``import X``, ``from X
    import Y`` as ``X.Y`` (Y may be a submodule: ``from trolley_env import env`` imports ``trolley_env.env``;
    :func:`layer` takes the longest prefix, so a name defined in ``X`` counts as ``X``), and
    ``importlib.import_module("X")`` / ``__import__("X")`` with a literal name (:func:`dynamic_imports`)."""
    tree = ast.parse(code)
    found = dynamic_imports(tree, package)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against the package
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            found += [(node.lineno, base if a.name == "*" else f"{base}.{a.name}".lstrip(".")) for a in node.names]
    return sorted(found)


def dynamic_imports(tree: ast.AST, package: str) -> list[tuple[int, str]]:
    """(line, module) of every call of :data:`DYNAMIC_IMPORTS` (also under an alias, ``from importlib import
    import_module as load``) whose name is a literal, positional or ``name=``; a relative name resolved
    against its literal ``package`` argument, else against ``package``."""
    aliases = set(DYNAMIC_IMPORTS)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == "importlib":
            aliases |= {a.asname for a in node.names if a.name in DYNAMIC_IMPORTS and a.asname}
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        func = node.func  # importlib.import_module(...), or a bare name bound to it (an alias only bare)
        if not (isinstance(func, ast.Attribute) and func.attr in DYNAMIC_IMPORTS
                or isinstance(func, ast.Name) and func.id in aliases):
            continue
        arguments = {k.arg: k.value for k in node.keywords if k.arg}
        name = node.args[0] if node.args else arguments.get("name")
        anchor = node.args[1] if len(node.args) > 1 else arguments.get("package")
        if isinstance(name, ast.Constant) and isinstance(name.value, str):
            base = anchor.value if isinstance(anchor, ast.Constant) and isinstance(anchor.value, str) else package
            found.append((node.lineno, importlib.util.resolve_name(name.value, base)))
    return found


def violations(source: str, found: list[tuple[int, str]]) -> list[str]:
    """The imports of module ``source`` that run upward or across the two policy packages."""
    own = layer(source)
    assert own is not None, source
    bad = []
    for line, target in found:
        their = layer(target)
        if their is None:
            continue  # third party
        if their[0] > own[0]:
            bad.append(f"line {line}: {target} (layer {their[0]}) from layer {own[0]}")
        top, mine = target.split(".")[0], source.split(".")[0]
        if top in PEERS and mine in PEERS and top != mine:
            bad.append(f"line {line}: {target}: the two policy packages do not import each other")
    return bad


def project_modules() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def test_every_module_has_a_layer() -> None:
    """Each module is named in LAYERS (itself or its subpackage): a new module of ``trolley_env`` does not fall
    to the bottom layer through the package's own prefix unnoticed."""
    unplaced = []
    for path in project_modules():
        name = module_name(path)
        found = layer(name)
        if found is None or (found[1] == "trolley_env" and name != "trolley_env"):
            unplaced.append(name)
    assert not unplaced, f"modules without a layer in LAYERS: {unplaced}"


@pytest.mark.parametrize("path", project_modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_import_runs_upward(path: Path) -> None:
    bad = violations(module_name(path), imports(path))
    assert not bad, f"{module_name(path)} imports upward:\n" + "\n".join(bad)


def test_the_rule_catches_upward_imports_in_function_bodies_and_across_the_policies() -> None:
    lazy = "def f():\n    from agents.policy import load\n    return load\n"
    assert violations("trolley_env.evaluation.probe", imports_of(lazy, "trolley_env.evaluation")) == [
        "line 2: agents.policy.load (layer 8) from layer 7"
    ]
    relative = "from ..evaluation import summarize\n"  # trolley_env.safety -> trolley_env.evaluation
    assert violations("trolley_env.safety.probe", imports_of(relative, "trolley_env.safety")) != []
    parent = "from trolley_env import env\n"  # a higher submodule through its parent package
    assert violations("trolley_env.safety.probe", imports_of(parent, "trolley_env.safety")) == [
        "line 1: trolley_env.env (layer 5) from layer 2"
    ]
    assert violations("trolley_env.safety.probe", imports_of("from .. import evaluation\n", "trolley_env.safety"))
    below = "from trolley_env import model\n"
    assert violations("trolley_env.safety.probe", imports_of(below, "trolley_env.safety")) == []
    dynamic = "import importlib\n\ndef f():\n    return importlib.import_module('agents.policy')\n"
    assert violations("trolley_env.evaluation.probe", imports_of(dynamic, "trolley_env.evaluation")) == [
        "line 4: agents.policy (layer 8) from layer 7"
    ]
    for call in ("importlib.import_module('..evaluation', 'trolley_env.safety')",  # relative, its own anchor
                 "importlib.import_module(name='agents.policy')",  # by keyword
                 "load('agents.policy')"):  # under an alias
        probe = f"import importlib\nfrom importlib import import_module as load\n\ndef f():\n    return {call}\n"
        assert violations("trolley_env.safety.probe", imports_of(probe, "trolley_env.safety")), call
    alias_elsewhere = "import pickle\nfrom importlib import import_module as load\n\npickle.load('agents.policy')\n"
    assert violations("trolley_env.safety.probe", imports_of(alias_elsewhere, "trolley_env.safety")) == []
    computed = "import importlib\n\ndef f(name):\n    return importlib.import_module(name)\n"  # an entry point
    assert violations("trolley_env.evaluation.probe", imports_of(computed, "trolley_env.evaluation")) == []
    across = "import baselines.policy\n"
    assert violations("agents.probe", imports_of(across, "agents")) == [
        "line 1: baselines.policy: the two policy packages do not import each other"
    ]


def project_imports(path: Path) -> list[tuple[int, str]]:
    """(line, project module) of every import of ``path`` that names a module of the three packages: the
    longest existing module a target starts with (``trolley_env.config.ConfigError``: ``trolley_env.config``)."""
    modules = {module_name(p) for p in project_modules()}
    found = []
    for line, target in imports(path):
        while target and target not in modules:
            target = target.rpartition(".")[0]
        if target:
            found.append((line, target))
    return found


def test_no_import_cycles_between_modules() -> None:
    """No two modules import each other, directly or around a loop, counting imports in function bodies too
    (a lazy import that only dodges a cycle at import time is still a cycle in the design)."""
    graph = {module_name(p): {t for _, t in project_imports(p)} - {module_name(p)} for p in project_modules()}
    cycles = []
    for start in graph:
        stack, seen = [(start, (start,))], set()
        while stack:
            node, trail = stack.pop()
            for nxt in graph.get(node, ()):
                if nxt == start:
                    cycles.append(" -> ".join((*trail, start)))
                elif nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, (*trail, nxt)))
    assert not cycles, "import cycles:\n" + "\n".join(sorted(set(cycles)))


def _outside_functions(tree: ast.AST) -> set[int]:
    """Line numbers of the import statements of ``tree`` that do not stand in a function body."""
    inside = {
        id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
        for n in ast.walk(f) if isinstance(n, (ast.Import, ast.ImportFrom))
    }
    return {n.lineno for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom)) and id(n) not in inside}


#: What the environment package never imports (DESIGN.md 4: no CasADi, no torch; the policy packages' own).
CORE_NEVER = ("casadi", "torch", "stable_baselines3", "tensorboard")


@pytest.mark.parametrize("path", sorted((ROOT / "trolley_env").rglob("*.py")), ids=lambda p: str(p.relative_to(ROOT)))
def test_the_core_imports_no_casadi_torch_and_ray_only_in_the_sweep_runner(path: Path) -> None:
    """docs/architecture.md: ``trolley_env`` imports neither CasADi, torch nor Ray at import time (Ray only
    inside the sweep runner); the layer rule above sees only project modules, so it is checked here."""
    name, tree = module_name(path), ast.parse(path.read_text())
    top_level = _outside_functions(tree)
    bad = []
    for line, target in imports(path):
        top = target.split(".")[0]
        if top in CORE_NEVER:
            bad.append(f"line {line}: {target}")
        elif top == "ray" and (line in top_level or not name.startswith("trolley_env.evaluation.sweep")):
            bad.append(f"line {line}: {target} (Ray only in a function body of trolley_env.evaluation.sweep)")
    assert not bad, f"{name}:\n" + "\n".join(bad)


def _helper_names() -> set[str]:
    """Top-level names that are test or benchmark code, not installed: the folders and their modules (pytest
    puts tests/ on sys.path, so a package importing ``real_helpers`` would pass the tests and fail installed)."""
    names = {"tests", "benchmarks", "docs", "conftest"}
    for folder in ("tests", "benchmarks", "docs"):
        names |= {p.stem for p in (ROOT / folder).glob("*.py")}
    return names


@pytest.mark.parametrize("path", project_modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_installed_packages_import_no_test_or_benchmark_code(path: Path) -> None:
    helpers = _helper_names()
    bad = [f"line {line}: {target}" for line, target in imports(path) if target.split(".")[0] in helpers]
    assert not bad, f"{module_name(path)} imports test or benchmark code:\n" + "\n".join(bad)
