"""Where numba keeps the compiled kernels.

numba's on-disk cache checks only the source file of the function it loads, not the files of the functions that
function calls, so after an edit in one module a kernel cached from another can run stale machine code. The cache
therefore lives in a folder named after a hash of all engine sources: any change to the engine starts a fresh one.
The root is $NUMBA_CACHE_DIR if set, else ~/.cache/puffviz (or $XDG_CACHE_HOME/puffviz).
"""

import hashlib
import os
from pathlib import Path


def engine_cache_dir() -> Path:
    here = Path(__file__).resolve().parent
    digest = hashlib.sha1()
    for path in sorted(here.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    root = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "puffviz")
    return Path(root) / f"engine-{digest.hexdigest()[:16]}"


def configure() -> None:
    import numba

    numba.config.CACHE_DIR = str(engine_cache_dir())
