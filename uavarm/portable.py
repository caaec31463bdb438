"""Elementwise functions that give the same bits on every CPU.

numpy picks a kernel for its transcendental functions by the CPU it runs on: where AVX-512 is
present ``np.exp`` takes a vectorised kernel whose results differ from the others' in the last
bit. A closed loop can grow such a bit into a visible difference (the report's reactive runs
did), so that a report written on another machine differs. The functions here take the C
library's scalar function for every element instead: the same bits on every CPU with the same
C library, at about 0.1 µs an element. Use them where an array of such values feeds the closed
loop, the learner's rewards or a tracked output; numpy's own are fine elsewhere.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["exp"]


def exp(x: ArrayLike) -> NDArray[np.float64]:
    """``e**x`` elementwise (float64, the shape of ``x``), through ``math.exp``."""
    a = np.asarray(x, dtype=float)
    return np.fromiter(map(math.exp, a.ravel().tolist()), dtype=float,
                       count=a.size).reshape(a.shape)
