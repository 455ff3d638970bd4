"""The one compiler setting every kernel function shares, and where its machine code is cached.

* ``cache=True``: compiled code is stored on disk, so only the first process compiles
  (``docs/architecture.md``, "Compiled kernel").
* ``nogil=True``: the compiled code releases the GIL, so a dashboard thread can step one run
  while another serves a request, and Python threads run a batch's runs on every core.
* ``error_model="numpy"``: a division by zero gives inf/NaN as in numpy instead of raising; the
  kernel reports failures as status codes that the Python side turns into the reference's
  exceptions.
* ``_nrt=False``: no reference counting. The kernel allocates nothing; every array it touches
  belongs to a caller that holds it for the whole call. Numba otherwise increments and
  decrements an atomic reference count for every array of every struct-of-arrays argument at
  every call, which measured 2.8 us of a 4.5 us closed-loop sample. (A private numba option,
  stable for years; numba is pinned in ``constraints.txt``.)
* No ``fastmath``: IEEE semantics operation for operation, so the kernel reproduces the
  plain-Python reference to the last bit wherever the reference computes the same way.

Where the cache lives. Numba keys a cached function on its own source file only, so changing
:mod:`kneebrace.kernel.plant` would leave :mod:`kneebrace.kernel.loop`'s cached code (which
contains the old plant) in use. The cache directory is therefore named after a hash of every
kernel source file and the numba and llvmlite versions: any change compiles afresh. It is placed
under ``NUMBA_CACHE_DIR`` if that is set, else in ``kneebrace/kernel/__pycache__`` if the
installation is writable, else under ``$XDG_CACHE_HOME/kneebrace`` (``~/.cache/kneebrace``); if
none is writable the kernel compiles in every process.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Final, TypeVar

import llvmlite
import numba
import numpy as np

__all__ = [
    "CACHE_DIR",
    "FALSE",
    "TRUE",
    "DirectCall",
    "bisect_right",
    "code",
    "kernel_function",
    "numba_config",
    "py_max",
    "py_min",
]

#: numba's run-time configuration (``NUMBA_CACHE_DIR`` is ``CACHE_DIR``), set by environment.
numba_config: Any = numba.config

F = TypeVar("F", bound=Callable[..., Any])

_KERNEL_DIR = Path(__file__).resolve().parent


def _source_hash() -> str:
    digest = hashlib.sha256(f"numba {numba.__version__} llvmlite {llvmlite.__version__}".encode())
    for path in sorted(_KERNEL_DIR.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _writable(directory: Path) -> bool:
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError:
        return False
    return True


def _cache_directory() -> Path | None:
    """The kernel's cache directory (see the module docstring), or None if nothing is writable."""
    name = f"kernel-{_source_hash()}"
    user_cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "kneebrace"
    candidates = [_KERNEL_DIR / "__pycache__", user_cache]
    if numba_config.CACHE_DIR:
        candidates.insert(0, Path(numba_config.CACHE_DIR))
    for root in candidates:
        if _writable(root / name):
            return root / name
    return None


#: Where compiled kernel code is cached (None: not cached).
CACHE_DIR = _cache_directory()


@contextmanager
def _caching_into_kernel_directory() -> Iterator[None]:
    # Numba picks a cached function's directory when the decorator runs (``enable_caching``).
    previous = numba_config.CACHE_DIR
    numba_config.CACHE_DIR = str(CACHE_DIR) if CACHE_DIR is not None else previous
    try:
        yield
    finally:
        numba_config.CACHE_DIR = previous


def _compile(function: F, **options: Any) -> F:
    with _caching_into_kernel_directory():
        compiled = numba.njit(
            cache=CACHE_DIR is not None, nogil=True, error_model="numpy", **options
        )(function)
    return compiled


def kernel_function(function: F) -> F:
    """Compile ``function`` in nopython mode with the kernel's settings (cached on disk)."""
    return _compile(function, _nrt=False)


class DirectCall:
    """A kernel function called from Python without numba's per-call argument typing.

    Typing a struct-of-arrays argument costs numba's dispatcher tens of microseconds per call;
    this compiles (or loads) the function for the first call's argument types and then calls
    that machine code directly (about 1 us). Every later call must pass arguments of exactly
    those types: the callers are the kernel's own adapters, which pass their own arrays (fixed
    dtype, dimensions and C layout) and explicit ``int``/``float``/``bool`` scalars.
    """

    def __init__(self, function: Any) -> None:
        self._function = function
        self._entry: Callable[..., Any] | None = None

    def __call__(self, *args: Any) -> Any:
        if self._entry is None:
            signature = tuple(numba.typeof(arg) for arg in args)
            self._entry = self._function.compile(signature)
        return self._entry(*args)


def code(value: int) -> int:
    """An integer constant the kernel passes as an argument (a kind, a column, a DoF), as an
    ``int64``: numba compiles a function once per *literal* int argument value, which for the
    kernel's event kinds and columns meant dozens of extra specialisations to compile. (Python
    code uses it as the int it is.)"""
    return np.int64(value)  # type: ignore[return-value]


#: Boolean constants passed as arguments, for the same reason.
TRUE: Final = np.bool_(True)
FALSE: Final = np.bool_(False)


@kernel_function
def py_max(a, b):
    """Python's ``max(a, b)`` exactly: ``a`` unless ``b > a`` (so NaN and -0.0 behave alike)."""
    return b if b > a else a


@kernel_function
def py_min(a, b):
    """Python's ``min(a, b)`` exactly: ``a`` unless ``b < a``."""
    return b if b < a else a


@kernel_function
def bisect_right(values, n, x):
    """:func:`bisect.bisect_right` on ``values[:n]`` (increasing): how many are ``<= x``."""
    lo = 0
    hi = n
    while lo < hi:
        mid = (lo + hi) // 2
        if x < values[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo
