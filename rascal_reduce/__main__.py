"""``python -m rascal_reduce``."""

import sys

from .cli import main

sys.exit(main())
