"""The onboard heap reserve (auvgraph/graph/heap.py), each case in its own interpreter: the reserve
changes the process's allocator for good."""

import subprocess
import sys

import pytest

from auvgraph.graph import heap

#: allocate and write 64 MB in 1 MB arrays, free them; print the minor page faults that took
_PROBE = r'''
import resource, sys
import numpy as np
from auvgraph.graph import heap
mb = float(sys.argv[1])
if mb > 0:
    heap.reserve(mb)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
blocks = [np.ones(2 ** 17) for _ in range(64)]   # 64 × 1 MB, below the 32 MB mmap threshold
after = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
del blocks
heap.release_freed_memory()
print(after - before, heap.reserved_mb())
'''


def _probe(mb: float) -> tuple[int, float]:
    done = subprocess.run([sys.executable, "-c", _PROBE, str(mb)], capture_output=True, text=True, check=True)
    faults, reserved = done.stdout.split()
    return int(faults), float(reserved)


@pytest.mark.skipif(heap._libc() is None, reason="the reserve needs glibc")
def test_a_reserved_heap_serves_later_allocations_without_page_faults():
    faults_plain, reserved_plain = _probe(0)
    faults_reserved, reserved = _probe(128)
    assert reserved_plain == 0.0
    assert reserved == pytest.approx(128, abs=16)
    # 64 MB written is ~16 000 pages: each faults once on a fresh heap, none from the reserve
    assert faults_plain > 10_000
    assert faults_reserved < faults_plain / 20


def test_the_reserve_rejects_a_size_that_is_not_positive():
    with pytest.raises(ValueError, match="positive size"):
        heap.reserve(0)


@pytest.mark.skipif(heap._libc() is None or not hasattr(heap._libc(), "mallinfo2"), reason="needs glibc 2.33")
def test_the_heap_in_use_follows_what_is_allocated():
    import numpy as np

    before = heap.heap_in_use_mb()
    block = np.ones(2 ** 22)   # 32 MB
    assert heap.heap_in_use_mb() - before == pytest.approx(32, abs=2)
    del block
