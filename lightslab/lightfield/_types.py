"""Array type aliases shared by every package (``from lightslab.lightfield import F64``).

Aliases only: they name the dtype, not the shape or the units; each function's docstring
states those (and the frame, for poses and points).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
U8 = NDArray[np.uint8]
U16 = NDArray[np.uint16]
U32 = NDArray[np.uint32]
U64 = NDArray[np.uint64]
I64 = NDArray[np.int64]
