"""``python -m puffviz ...`` is the ``puffviz`` command."""

import sys

from .cli import main

sys.exit(main())
