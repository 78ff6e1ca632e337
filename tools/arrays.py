"""The image scale shared by the tools (restoration, metrics, benchmark).

Their array aliases are :mod:`lbds.schemas.arrays`'s, re-exported here.

One convention for every consumer of images: integer images are divided by their dtype's
maximum (255 for ``uint8``), booleans become 0 and 1, float images are taken as they are
(expected in ``[0, 1]``). :func:`as_unit_float` applies it; each caller checks the shapes it
accepts first.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from lbds.schemas.arrays import AnyFloatArray, FloatArray
from lbds.schemas.errors import InputError

__all__ = ["AnyFloatArray", "FloatArray", "as_unit_float"]


def as_unit_float(
    image: npt.ArrayLike, name: str, *, dtype: npt.DTypeLike | None = None
) -> AnyFloatArray:
    """``image`` on the ``[0, 1]`` scale of the module docstring, as floats.

    Args:
        image: an array of any shape (the caller checks the shape).
        name: the argument's name, for error messages.
        dtype: the float type of the result; None keeps float32 and float64 as they are and
            gives float32 for everything else (integers, booleans, float16).

    Returns:
        The converted array; ``image`` itself when it already has the float type asked for.

    Raises:
        InputError: an unsupported dtype (complex, object, …) or a NaN or infinite value.
    """
    arr = np.asarray(image)
    if dtype is not None:
        target = np.dtype(dtype)
    elif arr.dtype == np.float32 or arr.dtype == np.float64:
        target = arr.dtype
    else:
        target = np.dtype(np.float32)
    if arr.dtype == np.bool_:
        out = arr.astype(target)
    elif np.issubdtype(arr.dtype, np.integer):
        out = arr.astype(target) / target.type(np.iinfo(arr.dtype).max)
    elif np.issubdtype(arr.dtype, np.floating):
        out = arr.astype(target, copy=False)
    else:
        raise InputError(f"{name} has unsupported dtype {arr.dtype}")
    if not np.all(np.isfinite(out)):
        raise InputError(f"{name} contains NaN or infinite values")
    return out
