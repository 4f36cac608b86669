"""The reduction's stages (docs/architecture.md) and the orchestrator that runs them in
their real order (reduce.py). It imports physics, flightlog and core, never products."""
