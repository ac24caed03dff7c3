"""Every engine kernel is compiled with the engine's shared numba options (engine/jit.py).

Compared against numba's own record of each dispatcher's options, not against the source: a kernel decorated with a
plain ``numba.njit`` (with the C-callable wrapper nothing uses, about 0.03 s of a cold start per kernel) fails here.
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
    wrong = sorted(name for name, d in kernels.items() if d.targetoptions.get("no_cfunc_wrapper") is not True)
    assert not wrong, wrong


def test_the_shared_options_cache_and_drop_the_c_wrapper():
    assert JIT_OPTIONS == {"cache": True, "no_cfunc_wrapper": True}
