"""The array type aliases of lbds (one home, one meaning each).

Shapes are given in each function's docstring; these aliases name the element type only.
"""

from typing import Any

import numpy as np
from numpy.typing import NDArray

#: float64 arrays: times, poses, rotations, pixel coordinates, kernels being computed.
FloatArray = NDArray[np.float64]
#: Arrays of any float precision (restoration and metrics keep float32 where they get it).
AnyFloatArray = NDArray[np.floating[Any]]
#: int64 arrays: counters, frame ids, indices.
IntArray = NDArray[np.int64]
