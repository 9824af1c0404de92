"""iocsim: a simulated misaligned CESR-like storage ring, and a soft IOC serving it."""

__version__ = "0.1.0"
