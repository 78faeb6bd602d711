"""Numba options, in one place so that every kernel is compiled the same way.

``cache=True`` keeps compiled kernels next to the sources between runs;
``nogil=True`` lets the service run queries in a worker thread while frames
keep arriving. ``fastmath`` stays off: kernels use infinities as sentinels and
compare against thresholds exactly, so that online and batch results agree
bit for bit.
"""

from __future__ import annotations

from numba import njit

NJIT_OPTIONS = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


def kernel(func):
    """Compile ``func`` with the project's numba options."""
    return njit(**NJIT_OPTIONS)(func)
