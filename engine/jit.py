"""How the engine's kernels are compiled: numba's ``njit`` with the options every kernel shares.

- ``cache=True``: the machine code is kept on disk, so only a first start compiles (where: _cache.py).
- ``no_cfunc_wrapper=True``: for every kernel numba otherwise also builds a C-callable wrapper (for use through a
  function pointer, ``cfunc`` style), which nothing here calls. It cost about 0.03 s a kernel (12 small kernels and
  their caller: 2.9 s of compilation with it, 2.5 s without), and a cold start of copper with collisions (75
  kernels) compiles about 1.3 s less without it (median of 6 alternated pairs, -0.7..4.1 s, of some 50 s).
- ``nogil=True``: a kernel called from Python releases the GIL while it runs (a call from another kernel has no GIL
  to release). Other Python threads then run beside an advancing simulation, and simulations advanced on several
  threads use several cores: two copper runs with collisions (12,800 particles, one numba thread each, to 0.25 s)
  advanced at once on two threads took 1.26x (0.69..1.52) the time of one alone, against 2.13x (1.77..2.63) when the
  event loop held the GIL (six alternated pairs). The app's sessions and its drawing thread are such threads.

The Python wrapper is kept: every kernel can be called from Python (tests, notebooks), and numba crashes the process
when a kernel compiled without that wrapper is.
"""

import numba as nb

JIT_OPTIONS = {"cache": True, "no_cfunc_wrapper": True, "nogil": True}


def kernel(**options):
    """``numba.njit`` with :data:`JIT_OPTIONS` and ``options`` (e.g. ``_nrt=False``): ``@kernel()`` over a function."""
    return nb.njit(**JIT_OPTIONS, **options)
