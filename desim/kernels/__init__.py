"""Compiled kernels of the engine's hot loops (private: the checked API calls them).

Each kernel is a numba ``@njit`` function on float and int arrays and scalars: arrays in,
arrays (or a tuple of floats) out, no Python objects inside, no ``fastmath`` (IEEE
semantics, no reassociation, so every sum is taken in the order the code states).
Inputs are not checked here: :mod:`desim.geometry`, :mod:`desim.density` and
:mod:`desim.navigation` validate them, or the engine built them valid.

* :mod:`desim.kernels.gauss` - Gaussian-mixture mass, first and second moment of convex
  cells (the semi-analytic method of :class:`desim.density.GaussianMixture`).
* :mod:`desim.kernels.poly` - bounded Voronoi cells of few generators by half-plane
  clipping and their exact uniform moments (eq. 1-2), for fleets up to
  ``desim.sizes.SMALL_FLEET``.

Compiled code is cached on disk (``cache=True``: ``__pycache__`` beside the sources,
else numba's user-wide cache directory, else ``NUMBA_CACHE_DIR`` when set); the first
call after an install compiles (about a second per kernel), later processes load it.
Where no cache location is writable (a read-only install and a read-only home) the
kernels compile in memory in every process instead of failing: :func:`jit`.

The Python kernels they replaced are kept as the reference in
``tests/desim/kernels_reference.py``; ``tests/desim/test_kernels.py`` holds each
compiled kernel to it at 1e-12 on thousands of random and degenerate cells.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

from numba import njit

__all__ = ["jit"]

F = TypeVar("F", bound=Callable[..., Any])


def jit(fn: F) -> F:
    """``njit(cache=True)``, or ``njit`` without a disk cache where none can be written.

    numba looks for a writable cache directory when the function is decorated and raises
    ``RuntimeError`` if it finds none; compiling in memory is slower to start but correct.
    """
    try:
        return cast(F, njit(cache=True)(fn))
    except RuntimeError:
        return cast(F, njit(cache=False)(fn))
