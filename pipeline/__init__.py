"""Processing pipeline: pure functions on numpy arrays (no I/O, no asyncio).

Numba kernels live in private modules; the public functions validate their
input, pick the dtype, call a kernel and return new arrays.
"""
