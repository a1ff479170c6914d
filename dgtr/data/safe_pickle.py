"""Loading DexGraspNet's pickled ``.npy`` files without running code from them.

``numpy.load(..., allow_pickle=True)`` executes whatever the pickle asks for. Here the
pickle stream of an object-array ``.npy`` is read with :class:`RestrictedUnpickler`,
which resolves only the few globals that numpy arrays, dicts, lists, strings and
numbers need; any other global (``os.system``, ``builtins.eval``, ...) raises
:class:`UnsafePickleError` before anything is called.

The allowed numpy globals are themselves narrowed: ``numpy.ndarray`` resolves to an
inert marker that only :func:`numpy.core.multiarray._reconstruct` accepts (a pickle
that calls ``ndarray(shape, dtype=object, buffer=...)`` directly would otherwise build
an array of attacker-chosen object pointers), and ``numpy.dtype`` refuses dtypes that
hold objects inside structured fields.
"""
from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np
from numpy.lib import format as npy_format

__all__ = ["UnsafePickleError", "RestrictedUnpickler", "load_npy"]


class UnsafePickleError(pickle.UnpicklingError):
    """The file asked for a global outside the allow-list."""


class _NdarrayMarker:
    """Stands in for ``numpy.ndarray`` in a pickle: calling it is refused."""

    def __new__(cls, *args, **kwargs):
        raise UnsafePickleError("refusing to call numpy.ndarray(...) from a pickle (raw-buffer arrays)")


def _safe_reconstruct(subtype, shape, dtype):
    if subtype is not _NdarrayMarker:
        raise UnsafePickleError(f"refusing to reconstruct an array of type {subtype!r}")
    return np.ndarray.__new__(np.ndarray, shape, _safe_dtype(dtype) if not isinstance(dtype, np.dtype) else dtype)


def _safe_dtype(*args, **kwargs):
    dt = np.dtype(*args, **kwargs)
    if dt.fields and dt.hasobject:
        raise UnsafePickleError("refusing a structured dtype with object fields")
    return dt


_SAFE = {
    ("numpy.core.multiarray", "_reconstruct"): _safe_reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _safe_reconstruct,
    ("numpy", "ndarray"): _NdarrayMarker,
    ("numpy", "dtype"): _safe_dtype,
}
_PASS_THROUGH = {
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("collections", "OrderedDict"),
    ("builtins", "dict"),
    ("builtins", "list"),
}


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that admits only numpy arrays/scalars, dicts, lists, strings and numbers."""

    def find_class(self, module: str, name: str):
        if (module, name) in _SAFE:
            return _SAFE[(module, name)]
        if (module, name) in _PASS_THROUGH:
            return super().find_class(module, name)
        raise UnsafePickleError(
            f"refusing to load global {module}.{name}: DexGraspNet files hold only numpy "
            "arrays, dicts, lists, strings and numbers")


def load_npy(path: str | Path):
    """Load a ``.npy`` file; object arrays go through :class:`RestrictedUnpickler`."""
    path = Path(path)
    with open(path, "rb") as f:
        try:
            version = npy_format.read_magic(f)
            read_header = {(1, 0): npy_format.read_array_header_1_0,
                           (2, 0): npy_format.read_array_header_2_0}.get(version)
            if read_header is None:
                raise ValueError(f"unsupported .npy version {version}")
            shape, fortran, dtype = read_header(f)
        except ValueError as e:
            raise ValueError(f"{path}: not a .npy file ({e})") from e
        if not dtype.hasobject:
            f.seek(0)
            return np.load(f, allow_pickle=False)
        data = f.read()
    try:
        arr = RestrictedUnpickler(io.BytesIO(data)).load()
    except UnsafePickleError as e:
        raise UnsafePickleError(f"{path}: {e}") from None
    except Exception as e:
        raise ValueError(f"{path}: corrupt pickle payload ({type(e).__name__}: {e})") from e
    if not isinstance(arr, np.ndarray):
        raise ValueError(f"{path}: pickle payload is a {type(arr).__name__}, not an array")
    if arr.dtype != dtype:
        raise ValueError(f"{path}: payload dtype {arr.dtype} differs from the header's {dtype}")
    return arr.reshape(shape, order="F" if fortran else "C")
