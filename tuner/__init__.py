"""tuner: online storage-ring tuning along Hessian knobs with RCDS and SPEA2."""

__version__ = "0.1.0"
