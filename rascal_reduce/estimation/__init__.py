"""The reduction's stages (docs/architecture.md) and the orchestrator that runs them in
their real order (reduce.py). It imports physics, flightlog and core, never products."""

#: the reduction's modes: the zero-phase prefilter and the smoother, or the paper's causal
#: prefilter and the forward filter only (here, light, for the CLI's option checks)
MODES = ("offline", "causal", "realtime")
