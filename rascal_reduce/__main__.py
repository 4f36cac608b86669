"""``python -m rascal_reduce``."""

from rascal_reduce.cli import console_main

console_main()
