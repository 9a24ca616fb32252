"""The one place ehakit imports numba: compiled kernels are cached on disk.

numba's cache only notices a change in the file that holds a function, not in the
functions it calls from other files. So the cache lives in a folder named after a hash of
every ehakit source file with compiled code: any edit there starts a fresh cache instead
of silently running stale machine code. ``NUMBA_CACHE_DIR`` set by the user wins.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import threading
from pathlib import Path

import numba
import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array


def _kernel_source_digest() -> str:
    root = Path(__file__).parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        text = path.read_bytes()
        if b"njit" in text:
            digest.update(path.relative_to(root).as_posix().encode())
            digest.update(text)
    return digest.hexdigest()[:16]


def cache_dir() -> Path:
    """Where compiled kernels are cached for this exact kernel source."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "ehakit" / f"numba-{numba.__version__}-{_kernel_source_digest()}"


if not os.environ.get("NUMBA_CACHE_DIR"):
    numba.config.CACHE_DIR = str(cache_dir())  # type: ignore[attr-defined]


def njit(func=None, *, inline: str = "never", nogil: bool = False, signature=None):
    """Compile ``func`` in nopython mode with an on-disk cache (first run pays once).

    ``@njit(inline="always")`` inlines the function into its callers at numba-IR level, so
    the loops that call it see straight-line arithmetic and can vectorise.
    ``@njit(nogil=True)`` releases the GIL while it runs, so Python threads can run it on
    several cores at once (the batch engine does).
    ``signature`` compiles once, for exactly those types (the kernels that take a
    controller's step as a first-class function value need it: no per-function copies),
    on the first call from Python (:class:`FixedSignature`): numba compiles or loads such a
    function where it is decorated, so importing a module would load every kernel in it,
    used or not (a ``simulate`` loaded the batch and analysis kernels).
    """

    def compile_(f):
        options = dict(cache=True, fastmath=False, error_model="numpy", nogil=nogil)
        if signature is not None and not numba.config.DISABLE_JIT:
            return FixedSignature(f, signature, options)
        if signature is not None:  # NUMBA_DISABLE_JIT: the plain function
            return numba.njit(signature, **options)(f)
        return numba.njit(inline=inline, **options)(f)

    return compile_ if func is None else compile_(func)


class FixedSignature:
    """A function compiled with one fixed signature when first called (then loaded from the
    disk cache in later processes); it is called from Python only. ``compiled()`` is the
    numba dispatcher; ``py_func`` the Python source."""

    def __init__(self, func, signature, options: dict):
        functools.update_wrapper(self, func)
        self.py_func, self.signature, self._options = func, signature, options
        self._dispatcher = None
        self._lock = threading.Lock()

    def compiled(self):
        """The dispatcher (compiled or loaded on the first call; thread-safe)."""
        if self._dispatcher is None:
            with self._lock:
                if self._dispatcher is None:
                    self._dispatcher = numba.njit(self.signature, **self._options)(self.py_func)
        return self._dispatcher

    def __call__(self, *args):
        return self.compiled()(*args)


@intrinsic
def row_view(typingctx, array, i):
    """``array[i]`` of a C-contiguous array, as a view that holds no reference.

    ``array[i]`` in compiled code builds a view that increments and later decrements the
    parent's reference count: two atomic operations, about 8 ns each, which add up in a
    loop that slices a dozen rows per sample (the batch kernel's lanes). This view carries
    no reference (its meminfo is null, as for ``numba.carray``), so it costs nothing to
    make; it is only valid while ``array`` is alive and must not be returned or stored.
    ``i`` is not bounds-checked (the kernels' indices are in range by construction).
    """
    if not (isinstance(array, types.Array) and array.layout == "C" and array.ndim >= 2):
        return None
    view_type = types.Array(array.dtype, array.ndim - 1, "C", readonly=not array.mutable)

    def codegen(context, builder, sig, args):
        parent = make_array(sig.args[0])(context, builder, value=args[0])
        index = context.cast(builder, args[1], sig.args[1], types.intp)
        shape = cgutils.unpack_tuple(builder, parent.shape, array.ndim)
        strides = cgutils.unpack_tuple(builder, parent.strides, array.ndim)
        data = cgutils.pointer_add(builder, parent.data, builder.mul(index, strides[0]))
        view = make_array(view_type)(context, builder)
        populate_array(
            view,
            data=builder.bitcast(data, parent.data.type),
            shape=cgutils.pack_array(builder, shape[1:]),
            strides=cgutils.pack_array(builder, strides[1:]),
            itemsize=parent.itemsize,
            meminfo=None,
        )
        return view._getvalue()

    return view_type(array, i), codegen


def index_of(cls: type) -> dict[str, int]:
    """Position of each dataclass field in its packed float64 vector."""
    return {f.name: i for i, f in enumerate(dataclasses.fields(cls))}


def pack(obj) -> np.ndarray:
    """Pack a parameter dataclass into a float64 vector in field order (numeric fields)."""
    return np.array(
        [float(getattr(obj, f.name)) for f in dataclasses.fields(obj) if "lo" in f.metadata],
        dtype=np.float64,
    )
