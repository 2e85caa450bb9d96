"""Loading pickles that come from other people without running their code.

GNM trajectory folders (`traj_data.pkl`) and label stores written before schema 3 hold
pickles. A pickle can name any callable and have it run on load, so these are read with an
unpickler that only builds plain data: builtin containers and scalars, and numpy arrays and
scalars (through numpy's own array reconstruction functions, which run no user code).
"""

from __future__ import annotations

import io
import pickle
from typing import Any

_ALLOWED = {
    ("builtins", name) for name in ("dict", "list", "tuple", "set", "frozenset", "bytes",
                                    "bytearray", "str", "int", "float", "complex", "bool",
                                    "slice", "range")
} | {
    ("collections", "OrderedDict"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
}


class UnsafePickleError(pickle.UnpicklingError):
    """The pickle asks for something other than plain data."""


class _DataUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        if module == "numpy" and name.endswith("DType"):  # numpy >= 2 dtype classes
            return super().find_class(module, name)
        raise UnsafePickleError(f"refusing to load {module}.{name}: only plain data "
                                "(containers, numbers, strings, numpy arrays) is allowed")


def load_data_pickle(data: bytes) -> Any:
    """Unpickle `data` if it holds only plain data; raise UnsafePickleError otherwise."""
    return _DataUnpickler(io.BytesIO(data)).load()
