"""Process pools of the generator (atlas strips, photos): spawned, one thread each.

spawn, not fork: the caller may hold TBB/OpenCV threads (a test session), which
forked children would inherit half-dead. Each worker runs single-threaded: the
pool already fills the cores, and idle library threads spinning beside the other
workers cost ~30 % more CPU time for the same photos.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
from collections.abc import Callable
from multiprocessing.pool import Pool
from typing import Any

_SINGLE = False


def single_threaded() -> None:
    """One thread for OpenCV, BLAS/OpenMP and ray casting in this process."""
    global _SINGLE
    import cv2
    import threadpoolctl

    threadpoolctl.threadpool_limits(1)
    cv2.setNumThreads(1)
    _SINGLE = True


def ray_threads() -> int:
    """Threads for open3d ray casting: 1 in a pool worker, 0 (all cores) otherwise."""
    return 1 if _SINGLE else 0


def keep_freed_memory() -> None:
    """Let glibc keep freed memory for reuse instead of unmapping it: every photo
    allocates and frees gigabytes of large temporaries, and mapping them afresh
    (page faults, zeroing) cost ~0.2 CPU-s a photo. Peak memory is unchanged."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(_M_MMAP_MAX, 0)
        libc.mallopt(_M_TRIM_THRESHOLD, 2**31 - 1)
    except (OSError, AttributeError):  # not glibc: keep the defaults
        pass


_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4  # glibc's mallopt parameters


def _start(initializer: Callable[..., None], initargs: tuple[Any, ...]) -> None:
    single_threaded()
    keep_freed_memory()
    initializer(*initargs)


def spawn_pool(workers: int, initializer: Callable[..., None], initargs: tuple[Any, ...]) -> Pool:
    """A spawned pool of single-threaded workers, each set up by `initializer`."""
    ctx = mp.get_context("spawn")
    return ctx.Pool(workers, initializer=_start, initargs=(initializer, initargs))
