"""``python -m rascal_reduce``."""

from .cli import console_main

console_main()
