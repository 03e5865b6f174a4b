"""numba compilation, one way for the whole package: no fastmath, cached where a cache directory is writable.

Without ``fastmath`` numba neither reassociates nor fuses multiply-adds, so compiled code repeats the
floating-point operations of the Python or numpy code it replaces, in order, and gives its results bit for bit
on any x86-64 CPU (``tests/test_compile_cache.py`` checks the generated code for it). ``error_model="numpy"``:
no division-by-zero checks, as numpy does not check either.

The cache and the files it depends on: numba keys a cached function on its own source file only, but compiled
code also bakes in what it reads from other modules at compile time (constants such as the C API's struct
offsets in :mod:`trolley_env.backends.bullet_capi`, the compiled functions it calls and inlines). Edit such a
module and leave the caller's file alone, and numba would load the old machine code. So the cache's stamp here
also covers the sources of every module of the same package the function's module imports, transitively: any
edit to one of them recompiles (``tests/test_compile_stamp.py`` edits a dependency between two processes).
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numba
from numba.core.caching import FunctionCache, IndexDataCacheFile


def jit(function: Callable[..., Any]) -> Any:
    """``numba.njit`` without fastmath, cached where a cache directory is writable (else compiled per process).

    The cache entry is valid only while the function's file and the package modules it imports are unchanged.
    """
    dispatcher = numba.njit(error_model="numpy")(function)
    try:
        dispatcher._cache = _DependencyCache(function)  # what numba's enable_caching sets, with a wider stamp
    except RuntimeError:  # numba found no writable cache location: compile in each process
        _warn_uncached()
    except (AttributeError, TypeError) as error:  # a numba whose cache internals moved: its own stamp only
        warnings.warn(f"numba {numba.__version__}: cannot widen the compile cache's stamp ({error}); a cached "
                      f"kernel is then stale when a module it imports changes (clear __pycache__/*.nbi, *.nbc)",
                      RuntimeWarning, stacklevel=2)
        dispatcher.enable_caching()
    return dispatcher


@functools.lru_cache(maxsize=1)
def _warn_uncached() -> None:
    """Once per process (on stderr, as warnings go): without a cache every new process compiles again."""
    warnings.warn("numba found no writable cache directory (the package's __pycache__, then ~/.cache/numba): "
                  "every process compiles trolley_env's kernels again (~15-20 s); set NUMBA_CACHE_DIR to a "
                  "writable directory to compile once", RuntimeWarning, stacklevel=3)


class _DependencyCache(FunctionCache):
    """numba's per-function cache whose stamp is numba's own (the function's file) plus :func:`dependency_digest`."""

    def __init__(self, function: Callable[..., Any]) -> None:
        super().__init__(function)
        stamp = (self._impl.locator.get_source_stamp(), dependency_digest(function.__module__))
        self._cache_file = IndexDataCacheFile(self._cache_path, self._impl.filename_base, stamp)


@functools.lru_cache(maxsize=None)
def dependency_digest(module: str) -> str:
    """SHA-256 over the sources of the modules of ``module``'s top-level package that it imports, transitively.

    Read from the import statements of each source file (absolute and relative, at any depth of the file), so
    it sees the imports without running anything. Memoized per process: a module's imports are read once.
    """
    package = module.partition(".")[0]
    digest = hashlib.sha256()
    for name, path in sorted(_package_imports(module, package).items()):
        digest.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def _package_imports(module: str, package: str) -> dict[str, Path]:
    """The source files of the modules of ``package`` that ``module`` imports, directly or through each other."""
    found: dict[str, Path] = {}
    pending = [module]
    while pending:
        for name in _direct_imports(pending.pop(), package):
            if name not in found and name != module:
                source = _source(name)
                if source is not None:
                    found[name] = source
                    pending.append(name)
    return found


@functools.lru_cache(maxsize=None)
def _direct_imports(module: str, package: str) -> tuple[str, ...]:
    """The modules of ``package`` that ``module``'s source file imports (none if it has no source)."""
    path = _source(module)
    return () if path is None else tuple(dict.fromkeys(_imported_modules(module, path, package)))


def _imported_modules(module: str, path: Path, package: str) -> Iterator[str]:
    """The modules of ``package`` one source file imports: ``import a.b``, ``from a import b`` (``a.b`` if a
    module, else ``a``), relative ones resolved against ``module``'s package. Names outside ``package`` are
    never looked up, so nothing else gets imported."""
    is_package = path.name == "__init__.py"
    parent = module if is_package else module.rpartition(".")[0]
    for node in _statements(ast.parse(path.read_bytes(), str(path)).body):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names if _within(alias.name, package))
        elif isinstance(node, ast.ImportFrom):
            base = importlib.util.resolve_name("." * node.level + (node.module or ""), parent) if node.level \
                else node.module or ""
            if _within(base, package):
                yield base
                yield from (f"{base}.{alias.name}" for alias in node.names
                            if _source(f"{base}.{alias.name}") is not None)


def _statements(body: list[ast.stmt]) -> Iterator[ast.stmt]:
    """Every statement in ``body`` and in the blocks nested in it (functions, classes, ifs, trys, loops, withs)."""
    for statement in body:
        yield statement
        for field in ("body", "orelse", "finalbody"):
            yield from _statements(getattr(statement, field, []))
        for clause in getattr(statement, "handlers", []) + getattr(statement, "cases", []):
            yield from _statements(clause.body)  # except handlers and match cases hold their own body


def _within(name: str, package: str) -> bool:
    """Whether module ``name`` is ``package`` or inside it."""
    return name == package or name.startswith(package + ".")


@functools.lru_cache(maxsize=None)
def _source(module: str) -> Path | None:
    """The source file of an importable module, or None (a name that is no module, a built-in, no source)."""
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        return None
    if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
        return None
    return Path(spec.origin)
