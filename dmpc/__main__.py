"""``python -m dmpc run ...`` (same as the ``dmpc`` console script)."""

import sys

from .cli import main

sys.exit(main())
