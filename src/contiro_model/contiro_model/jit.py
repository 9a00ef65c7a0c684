"""One place for how contiro compiles its hot numerical kernels (numba, nopython mode).

Every kernel is ``@kernel``: ``numba.njit(cache=True, nogil=True)``. ``cache=True`` writes the
machine code next to the source (``__pycache__``), so only the first start on a machine pays
for compilation; ``nogil=True`` lets a kernel run beside other Python threads (the mock's physics
thread, the planner's worker) without holding the GIL. ``NUMBA_DISABLE_JIT=1`` in the
environment runs the same functions as plain Python (slow, but handy in a debugger).

The wrapper only exists so that strict typing keeps each kernel's own signature.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

__all__ = ['kernel']

_F = TypeVar('_F', bound=Callable[..., Any])


def kernel(fn: _F) -> _F:
    """Compile ``fn`` with numba (nopython, cached on disk, releases the GIL)."""
    return cast(_F, numba.njit(cache=True, nogil=True)(fn))
