"""Fault injection state of the simulated machine (no EPICS here).

Faults are set by tests through the ``SIM:`` PVs: beam loss, a stale, NaN or
INVALID beam-size monitor, setpoints clamped by drive limits closed around their
present values, a stuck magnet (see :class:`~iocsim.model.magnets.MagnetBank`)
and a slow drift of the vertical kickers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class KickerDrift:
    """A slow drift of the kickers along a fixed random direction.

    The drift adds ``rate * t * direction`` to the kicker outputs, where
    ``direction`` has unit rms over the kickers, so ``rate`` is the rms drift
    speed [rad/s].  Changing the rate keeps the offset already accumulated.

    Args:
        n_magnets: number of magnets the offset vector covers.
        kicker_mask: which of them are kickers.
        seed: seed of the drift direction.
    """

    def __init__(self, n_magnets: int, kicker_mask: np.ndarray, seed: int) -> None:
        kicker_mask = np.asarray(kicker_mask, dtype=bool)
        rng = np.random.default_rng([seed, 7])
        direction = np.zeros(n_magnets)
        raw = rng.standard_normal(int(kicker_mask.sum()))
        direction[kicker_mask] = raw / np.sqrt(np.mean(raw**2))
        self.direction = direction
        self.rate = 0.0
        self._offset_scale = 0.0
        self._t0 = 0.0

    def set_rate(self, rate: float, now: float) -> None:
        """Change the drift speed [rad/s] at time ``now``."""
        if not np.isfinite(rate):
            raise ValueError(f"drift rate must be finite, got {rate!r}")
        self._offset_scale = self.amplitude(now)
        self._t0 = now
        self.rate = float(rate)

    def amplitude(self, now: float) -> float:
        """Rms kicker offset accumulated by ``now`` [rad]."""
        return self._offset_scale + self.rate * (now - self._t0)

    def offset(self, now: float) -> np.ndarray:
        """Offset to add to the magnet outputs at ``now`` [SI]."""
        return self.amplitude(now) * self.direction

    def reset(self, now: float) -> None:
        """Stop drifting and remove the accumulated offset."""
        self.rate = 0.0
        self._offset_scale = 0.0
        self._t0 = now


@dataclass
class Faults:
    """Boolean faults; the stuck magnet and drift live with the magnets."""

    beam_loss: bool = False
    vbsm_stale: bool = False
    vbsm_nan: bool = False
    vbsm_invalid: bool = False
    setpoint_clamp: bool = False

    def clear(self) -> None:
        """Remove every boolean fault."""
        self.beam_loss = self.vbsm_stale = self.vbsm_nan = self.vbsm_invalid = self.setpoint_clamp = False
