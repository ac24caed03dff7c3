"""Work split over threads: fixed chunks of the particles, handed to a few threads in contiguous ranges.

The kernels that run this way release the GIL (``nogil=True``) and write only their own chunks' rows and sums, so
the result does not depend on the number of threads. Python threads are used instead of numba's parallel loops
because a parallel loop over the engine's state compiles for several seconds, and the engine runs few, long
parallel sections (one per batch of samples), where a thread hand-off (about 0.1 ms) costs nothing.
The number of threads is numba's (``numba.set_num_threads``, ``NUMBA_NUM_THREADS``).
"""

from concurrent.futures import ThreadPoolExecutor

import numba

_POOL = {"size": 0, "executor": None}


def _executor(size):
    if _POOL["size"] != size:
        if _POOL["executor"] is not None:
            _POOL["executor"].shutdown(wait=True)
        _POOL["executor"] = ThreadPoolExecutor(max_workers=size, thread_name_prefix="puffviz-engine")
        _POOL["size"] = size
    return _POOL["executor"]


def run_chunks(kernel, n_chunks, *args, min_chunks_per_thread=1):
    """Call ``kernel(c_lo, c_hi, *args)`` over contiguous ranges covering chunks 0 .. n_chunks - 1, one range per
    thread (the calling thread takes the last), and wait for all of them."""
    threads = max(1, min(numba.get_num_threads(), n_chunks // max(1, min_chunks_per_thread)))
    if threads == 1:
        kernel(0, n_chunks, *args)
        return
    bounds = [n_chunks * k // threads for k in range(threads + 1)]
    pool = _executor(threads - 1)
    futures = [pool.submit(kernel, bounds[k], bounds[k + 1], *args) for k in range(threads - 1)]
    kernel(bounds[-2], bounds[-1], *args)
    for f in futures:
        f.result()
