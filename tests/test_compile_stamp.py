"""The compile cache follows the sources compiled code depends on, not only the function's own file.

numba keys a cached function on its own file; compiled code also bakes in constants and compiled callees from
the modules it imports. ``trolley_env.compiled.jit`` widens the stamp to those modules' sources: a tiny package
in a temporary directory, four fresh processes sharing one cache directory, the dependency edited between the
second and the third.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from numba.core.caching import FunctionCache

import trolley_env
from trolley_env import compiled
from trolley_env.compiled import _package_imports, _statements, dependency_digest

#: the trolley_env this process tests (not another install the subprocess might find first)
SOURCE_ROOT = Path(trolley_env.__file__).resolve().parents[1]

MODULE_A = """
from stamp_demo.b import SCALE, tens
from trolley_env.compiled import jit


@jit
def f() -> int:
    return SCALE + tens()
"""
MODULE_B = """
from trolley_env.compiled import jit

SCALE = {scale}


@jit
def tens() -> int:
    return 10 * SCALE
"""
RUN = """
import json
from stamp_demo.a import f
print(json.dumps({"value": f(), "hits": sum(f.stats.cache_hits.values()), "misses": sum(f.stats.cache_misses.values())}))
"""


def _run(root: Path) -> dict[str, int]:
    """f() in a fresh process whose numba cache is ``root / "cache"``, with its cache hits and misses."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env["NUMBA_CACHE_DIR"] = str(root / "cache")
    env["PYTHONPATH"] = os.pathsep.join([str(root), str(SOURCE_ROOT), env.get("PYTHONPATH", "")])
    done = subprocess.run([sys.executable, "-c", RUN], cwd=root, env=env, capture_output=True, timeout=300)
    assert done.returncode == 0, done.stderr.decode()[-3000:]
    return json.loads(done.stdout)


def test_editing_an_imported_module_recompiles_and_an_unchanged_tree_loads_the_cache(tmp_path: Path) -> None:
    package = tmp_path / "stamp_demo"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text(MODULE_A)
    (package / "b.py").write_text(MODULE_B.format(scale=1))
    first, second = _run(tmp_path), _run(tmp_path)
    assert first == {"value": 11, "hits": 0, "misses": 1}
    assert second == {"value": 11, "hits": 1, "misses": 0}  # the stamp is stable across processes: the cache works
    (package / "b.py").write_text(MODULE_B.format(scale=20))  # a.py untouched: numba alone would load f's old code
    # (another size too, so Python's own bytecode cache, stamped by mtime in seconds and size, sees the edit)
    third, fourth = _run(tmp_path), _run(tmp_path)
    assert third == {"value": 220, "hits": 0, "misses": 1}
    assert fourth == {"value": 220, "hits": 1, "misses": 0}


def test_the_package_kernels_stamp_covers_the_modules_their_constants_come_from() -> None:
    """The struct offsets the compiled loop and the measurement read live in bullet_capi; the observation
    inlines the path kernels: each stamp changes with those files (the digest covers them by name)."""
    assert "trolley_env.backends.bullet_capi" in _package_imports("trolley_env.backends.compiled_forces", "trolley_env")
    assert "trolley_env.backends.bullet_capi" in _package_imports("trolley_env.backends.link_states", "trolley_env")
    assert "trolley_env.planning.path_kernels" in _package_imports("trolley_env.observation", "trolley_env")
    assert "trolley_env.env" not in _package_imports("trolley_env.observation", "trolley_env")  # no needless recompiles
    assert len(dependency_digest("trolley_env.observation")) == 64


NESTED_IMPORTS = """
import a
def f():
    try:
        import b
    except E:
        import c
    else:
        import d
    finally:
        import e
    match x:
        case 1:
            import g
    class K:
        if y:
            import h
        else:
            import i
    with z:
        for q in r:
            import j
        while w:
            import k
"""


def test_the_import_walk_finds_imports_in_every_nested_block() -> None:
    """A kernel's module may import inside a function, a try or a match: the stamp must still cover it."""
    found = [n.names[0].name for n in _statements(ast.parse(NESTED_IMPORTS).body) if isinstance(n, ast.Import)]
    assert sorted(found) == ["a", "b", "c", "d", "e", "g", "h", "i", "j", "k"]


def _twice(x: float) -> float:
    return 2.0 * x


def test_a_numba_whose_cache_internals_moved_warns_and_keeps_its_own_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    """The wider stamp reads numba internals; without them the kernels still compile and cache (with a warning
    that names the hazard), rather than the package failing to import."""

    def moved(function: object) -> None:
        raise AttributeError("'FunctionCache' object has no attribute '_impl'")

    monkeypatch.setattr(compiled, "_DependencyCache", moved)
    with pytest.warns(RuntimeWarning, match="cannot widen the compile cache's stamp"):
        kernel = compiled.jit(_twice)
    assert type(kernel._cache) is FunctionCache  # numba's own cache, stamped by this file
    assert kernel(2.5) == 5.0
