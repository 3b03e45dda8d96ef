"""omniteleop shared core: config, clocks, transport, latency stamping, Lie groups, backend protocols."""

__version__ = "0.1.0"
