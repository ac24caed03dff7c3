"""How the engine's kernels are compiled: numba's ``njit`` with the options every kernel shares.

- ``cache=True``: the machine code is kept on disk, so only a first start compiles (where: _cache.py).
- ``no_cfunc_wrapper=True``: for every kernel numba otherwise also builds a C-callable wrapper (for use through a
  function pointer, ``cfunc`` style), which nothing here calls. It cost about 0.03 s a kernel (12 small kernels and
  their caller: 2.9 s of compilation with it, 2.5 s without), and a cold start of copper with collisions (75
  kernels) compiles about 1.3 s less without it (median of 6 alternated pairs, -0.7..4.1 s, of some 50 s).

The Python wrapper is kept: every kernel can be called from Python (tests, notebooks), and numba crashes the process
when a kernel compiled without that wrapper is.
"""

import numba as nb

JIT_OPTIONS = {"cache": True, "no_cfunc_wrapper": True}


def kernel(**options):
    """``numba.njit`` with :data:`JIT_OPTIONS` and ``options`` (e.g. ``nogil=True``): ``@kernel()`` over a function."""
    return nb.njit(**JIT_OPTIONS, **options)
