"""Every engine kernel is compiled with the engine's shared numba options (engine/jit.py).

Compared against numba's own record of each dispatcher's options, not against the source: a kernel decorated with a
plain ``numba.njit`` (with the C-callable wrapper nothing uses, about 0.03 s of a cold start per kernel, and holding
the GIL while it runs, so that no other thread of the process runs Python meanwhile) fails here.
That every kernel is cached is checked by the compile bench's test (tests/test_bench.py: a second process compiles
nothing)."""

import importlib
import pkgutil

from numba.core.registry import CPUDispatcher

import engine
from engine.jit import JIT_OPTIONS


def _engine_kernels():
    for info in pkgutil.iter_modules(engine.__path__):
        module = importlib.import_module("engine." + info.name)
        for name, value in vars(module).items():
            if isinstance(value, CPUDispatcher) and value.py_func.__module__ == module.__name__:
                yield module.__name__ + "." + name, value


def test_every_engine_kernel_is_compiled_with_the_shared_options():
    kernels = dict(_engine_kernels())
    assert len(kernels) > 80, sorted(kernels)      # the engine's modules hold some 90 kernels
    for option in ("no_cfunc_wrapper", "nogil"):
        wrong = sorted(name for name, d in kernels.items() if d.targetoptions.get(option) is not True)
        assert not wrong, (option, wrong)


def test_the_shared_options_cache_drop_the_c_wrapper_and_release_the_gil():
    assert JIT_OPTIONS == {"cache": True, "no_cfunc_wrapper": True, "nogil": True}
