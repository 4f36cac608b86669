"""The floor of the package: errors, array helpers, resource paths, processes and atomic
files. It imports nothing else of the package; every other layer may import it."""
