"""Work split over threads: fixed chunks of the particles, handed to a few threads in contiguous ranges.

The kernels that run this way release the GIL (as every kernel does, engine/jit.py) and write only their own
chunks' rows and sums, so the result does not depend on the number of threads. Python threads are used instead of
numba's parallel loops because a parallel loop over the engine's state compiles for several seconds, and the engine
runs few, long parallel sections (one per batch of samples), where a thread hand-off (about 0.1 ms) costs nothing.

The number of threads is numba's for the calling thread (``numba.set_num_threads``, ``NUMBA_NUM_THREADS``). Several
simulations may advance at once on different threads (one per browser session in the app): the helper threads come
from one pool per size, created once under a lock and never shut down while the process lives, and every call waits
only for its own pieces.
"""

import threading
from concurrent.futures import ThreadPoolExecutor

import numba

_LOCK = threading.Lock()
_POOLS = {}


def _pool(size):
    with _LOCK:
        pool = _POOLS.get(size)
        if pool is None:
            pool = ThreadPoolExecutor(max_workers=size, thread_name_prefix=f"puffviz-engine-{size}")
            _POOLS[size] = pool
        return pool


def run_chunks(kernel, n_chunks, *args, threaded=True):
    """Call ``kernel(c_lo, c_hi, *args)`` over contiguous ranges covering chunks 0 .. n_chunks - 1, one range per
    thread (the calling thread takes the last), and wait for all of them. threaded=False: all on this thread."""
    threads = max(1, min(numba.get_num_threads(), n_chunks)) if threaded else 1
    if threads == 1:
        kernel(0, n_chunks, *args)
        return
    bounds = [n_chunks * k // threads for k in range(threads + 1)]
    pool = _pool(threads - 1)
    futures = [pool.submit(kernel, bounds[k], bounds[k + 1], *args) for k in range(threads - 1)]
    try:
        kernel(bounds[-2], bounds[-1], *args)
    finally:
        for f in futures:
            f.result()
