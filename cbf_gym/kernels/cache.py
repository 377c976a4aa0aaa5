"""numba's disk cache, keyed on the source of the files a kernel's compiled callees live in too.

``@njit(cache=True)`` keys a kernel's cache entry on its own file (a hash of
its source) and its bytecode, not on the functions it calls: numba links or
inlines a callee from another file into the kernel's object code, and after
an edit of that file the next import loads the old code silently (numba's
"Cache invalidation" notes in ``docs/source/user/jit.rst``; numba's tracker,
github.com/numba/numba/issues/1833, open since 2016, and pull/8396, which would
track such dependencies, not merged).
:func:`njit_cached` is ``njit(signature, cache=True)`` whose cache stamp also
holds a SHA-256 of every file in ``depends``: an edit there recompiles the
kernel at its next import, and loading an unchanged cache costs one hash of
each file. ``tests/kernels/test_segment_kernel.py`` edits a callee between two
processes and checks that the second one sees the edit.

It uses two numba internals (``Dispatcher._cache`` and the
``FunctionCache``/``CompileResultCacheImpl`` pair of
``numba.core.caching``, stable since numba 0.49); the test above fails if
they change.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
from types import ModuleType
from typing import Any, Callable

from numba import njit
from numba.core.caching import CompileResultCacheImpl, FunctionCache

__all__ = ["njit_cached"]


@functools.lru_cache(maxsize=None)
def _digest(path: str) -> bytes:
    """SHA-256 of a source file, once per process (a file is not edited under a running kernel)."""
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).digest()


class _LocatorWithDependencies:
    """A numba cache locator whose source stamp adds the hashes of ``files`` to the kernel file's own."""

    def __init__(self, locator: Any, files: tuple[str, ...]) -> None:
        self._locator, self._files = locator, files

    def __getattr__(self, name: str) -> Any:
        return getattr(self._locator, name)

    def get_source_stamp(self) -> tuple:
        return self._locator.get_source_stamp(), tuple(_digest(f) for f in self._files)


class _CacheImplWithDependencies(CompileResultCacheImpl):
    def __init__(self, py_func: Callable, files: tuple[str, ...]) -> None:
        super().__init__(py_func)
        self._locator = _LocatorWithDependencies(self._locator, files)


class _FunctionCacheWithDependencies(FunctionCache):
    def __init__(self, py_func: Callable, files: tuple[str, ...]) -> None:
        self._impl_class = functools.partial(_CacheImplWithDependencies, files=files)
        super().__init__(py_func)


def njit_cached(signature: Any = None, *, depends: tuple[ModuleType, ...], **options: Any) -> Callable:
    """``numba.njit(signature, cache=True, **options)``, recompiled when a module in ``depends`` changes.

    Args:
        signature: One numba signature, compiled at decoration (further compilation disabled, as
            ``njit`` does with a signature); ``None`` compiles at the first call.
        depends: The modules whose compiled functions the kernel calls.
        options: Other ``njit`` options.
    """
    files = tuple(inspect.getfile(module) for module in depends)

    def wrap(func: Callable) -> Any:
        dispatcher = njit(**options)(func)
        dispatcher._cache = _FunctionCacheWithDependencies(dispatcher.py_func, files)
        if signature is not None:
            dispatcher.compile(signature)
            dispatcher.disable_compile()
        return dispatcher

    return wrap
