"""Give big buffers back to the system: a service's resident memory stays near its working set after a
flood of large messages (docs/reliability.md, "Under load").

glibc's malloc serves a request above its mmap threshold with its own mapping, returned to the system
when freed. But the threshold is dynamic: each such free raises it to the freed size (up to 32 MiB), so
after one 8 MB message every later one is carved from the heap, and the heap's freed top stays resident.
Under 40 valid-looking 8 MB trajectories the learner grew by 35 MiB that way and kept it. Setting the
threshold explicitly turns the dynamic rule off (mallopt(3)). zenoh's buffers, Python's and numpy's all
come from the same malloc.

Elsewhere than glibc (musl, macOS) this does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

#: mallopt(3) parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD_BYTES = 256 * 1024  # a message's buffers above this are mappings of their own
TRIM_THRESHOLD_BYTES = 1024 * 1024  # freed heap top beyond this goes back at once


@functools.cache
def return_big_buffers() -> bool:
    """Fix malloc's thresholds (once per process); True when this is glibc and it took them."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)
    )
