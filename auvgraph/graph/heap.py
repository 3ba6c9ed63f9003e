"""The process heap of an onboard run: pages reserved before the loop, or free pages handed back.

A page of memory costs a page fault the first time the process touches it: the kernel
maps and zeroes it (in a virtual machine the hypervisor may have to back it too). The
full iSAM2's heap grows by about 1.1 GB over bluewater-1h, so its keyframes touch new
pages all through a mission; the fixed lag, whose window is freed and rebuilt at each
handover, touches them again after each handover hands the freed pages back
(:func:`release_freed_memory`). The faults gather in a few keyframes: first 1800 s of
bluewater-1h, full iSAM2, on the development machine (a Firecracker VM, 2 cores), 148 000
minor faults, a median of ~300 in each of the dearest 1 % of keyframes against 1 over all
(about 5 µs each here: 1 GB written once took 1.36 s).

:func:`reserve` is the real-time practice for that (as in the ROS 2 real-time guides:
touch the memory before the loop starts and keep it): glibc is told to keep freed memory
(no trim) and to serve allocations of up to 32 MB from the heap, and ``mb`` megabytes
are allocated, written and freed at once. Later allocations reuse those pages without a
fault, up to the size reserved. The resident size is then at least ``mb`` from the
start, whatever the smoother holds: :func:`heap_in_use_mb` reads what the allocator has
handed out. Locking the pages (``mlockall``, needs a privilege) is the wrapper's choice.
Only with glibc (Linux); elsewhere :func:`reserve` reserves nothing, :func:`release_freed_memory`
does nothing and :func:`heap_in_use_mb` gives None.
"""

from __future__ import annotations

import ctypes
import functools

#: glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
#: the largest mmap threshold glibc accepts on 64-bit (32 MB): larger blocks are always mmapped
_MMAP_THRESHOLD_MAX = 32 * 2 ** 20
_BLOCK = 16 * 2 ** 20 - 4096   # reserved in blocks below the threshold, so they come from the heap

_reserved_mb = 0.0   # what reserve() has touched in this process


@functools.cache
def _libc():
    """glibc, with malloc and free typed; None for another C library."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return None
    if not all(hasattr(libc, name) for name in ("malloc_trim", "mallopt", "malloc", "free")):
        return None
    libc.malloc.restype = ctypes.c_void_p
    libc.malloc.argtypes = [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    return libc


def reserve(mb: float) -> float:
    """Touch ``mb`` MB of heap now and keep it for later allocations (see the module docstring).

    The reserve is made in blocks of 16 MB (``mb`` is rounded to them, one block at least).
    Returns the megabytes reserved so far in the process (0 without glibc). Call it once,
    before the navigator's loop (it takes about 1.4 s per GB here); a second call adds to
    the reserve. While a reserve is held, :func:`release_freed_memory` keeps the pages."""
    global _reserved_mb
    if not mb > 0:
        raise ValueError(f"reserve needs a positive size in MB, not {mb!r}")
    libc = _libc()
    if libc is None:
        return 0.0
    libc.mallopt(_M_TRIM_THRESHOLD, 2 ** 31 - 1)
    libc.mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX)
    blocks = []
    try:
        for _ in range(max(int(round(mb * 2 ** 20 / _BLOCK)), 1)):
            p = libc.malloc(_BLOCK)
            if not p:
                break
            ctypes.memset(p, 0, _BLOCK)
            blocks.append(p)
    finally:
        for p in blocks:
            libc.free(p)
    _reserved_mb += len(blocks) * _BLOCK / 2 ** 20
    return _reserved_mb


def reserved_mb() -> float:
    """Megabytes :func:`reserve` has touched in this process."""
    return _reserved_mb


def release_freed_memory() -> None:
    """Give the heap's free pages back to the system (glibc's ``malloc_trim``), unless a reserve
    is held (:func:`reserve`: those pages are kept on purpose). Elsewhere nothing.

    A handover frees the old window (its Bayes tree, the dropped part's elimination),
    but glibc keeps the freed pages mapped, so the resident size would stay at the
    largest handover's peak (bluewater-1h, 30 s lag: 380 MB from the deep descent's
    handover on; handed back, 260-325 MB over each 120 s cycle)."""
    libc = _libc()
    if libc is not None and not _reserved_mb:
        libc.malloc_trim(0)


class _Mallinfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]


def heap_in_use_mb() -> float | None:
    """Megabytes the C allocator has handed out and not had back (glibc's ``mallinfo2``: heap in
    use plus mmapped blocks); None without it. Python's own small-object arenas are not in it."""
    libc = _libc()
    fn = getattr(libc, "mallinfo2", None) if libc is not None else None
    if fn is None:
        return None
    fn.restype = _Mallinfo2
    info = fn()
    return (info.uordblks + info.hblkhd) / 2 ** 20
