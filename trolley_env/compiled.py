"""numba compilation, one way for the whole package: no fastmath, cached where a cache directory is writable.

Without ``fastmath`` numba neither reassociates nor fuses multiply-adds, so compiled code repeats the
floating-point operations of the Python or numpy code it replaces, in order, and gives its results bit for bit
on any x86-64 CPU (``tests/test_compile_cache.py`` checks the generated code for it). ``error_model="numpy"``:
no division-by-zero checks, as numpy does not check either.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba


def jit(function: Callable[..., Any]) -> Any:
    """``numba.njit`` without fastmath, cached where a cache directory is writable (else compiled per process)."""
    try:
        return numba.njit(cache=True, error_model="numpy")(function)
    except RuntimeError:  # numba found no writable cache location: compile in each process
        return numba.njit(error_model="numpy")(function)
