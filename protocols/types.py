"""Type aliases shared by the packages."""

from typing import Any

import numpy as np
import numpy.typing as npt

F64Array = npt.NDArray[np.float64]
AnyArray = npt.NDArray[Any]
