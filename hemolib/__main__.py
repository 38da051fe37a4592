"""``python -m hemolib``: see :mod:`hemolib.cli`."""

import sys

from .cli import main

sys.exit(main())
