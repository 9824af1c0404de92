# Configuration of the simulated CESR-like ring, its soft IOC and the tuner.
# Every key is documented in docs/; unknown keys are refused with an error.
ring: {}
