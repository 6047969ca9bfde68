"""The vibration test: what is done to the body model, apart from the body model itself.

A :class:`VibrationTest` is the scenario's test (``docs/scenario.md``): the seat excitation,
the joint law the virtual arm obeys, the record's duration and rate, gravity and the
measurement noise. The body it is played on is a :class:`pilotdyn.model.body.BodyModel`;
:func:`pilotdyn.simulation.run.run_scenario` plays one on the other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ScenarioError
from ..model.laws import JointLaw
from .excitation import SeatExcitation
from .measurement import MeasurementNoise

__all__ = ["VibrationTest"]


@dataclass(frozen=True, eq=False)
class VibrationTest:
    """A virtual vibration test.

    Attributes
    ----------
    excitation : SeatExcitation
        The shaker's seat motion.
    law : JointLaw
        The imposed joint law (with gravity, the simulation gives it the equilibrium preload).
    duration : float
        s.
    sample_rate : float
        Hz, output rate of the channels.
    substeps : int or None
        Integration steps per output sample (None: chosen for stability, see
        :func:`pilotdyn.simulation.experiment.simulate`).
    gravity : ndarray of shape (3,)
        m/s^2, world frame: ``(0, 0, -9.80665)`` or zero (``docs/conventions.md``).
    noise : MeasurementNoise
        Noise put on the measured channels.
    cocontraction : ndarray of shape (6,) or None
        N m, scenario ``[law] cocontraction``: moments on the law coordinates whose
        self-equilibrated part is added to the equilibrium preload
        (:func:`pilotdyn.model.dynamics.imposed_law`).
    """

    excitation: SeatExcitation
    law: JointLaw
    duration: float = 30.0
    sample_rate: float = 200.0
    substeps: int | None = None
    gravity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    noise: MeasurementNoise = MeasurementNoise()
    cocontraction: np.ndarray | None = None

    def __post_init__(self):
        g = np.array(self.gravity, dtype=float).reshape(-1)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ScenarioError(f"gravity must be a finite vector of 3 components (m/s^2), got {self.gravity!r}")
        g.flags.writeable = False
        object.__setattr__(self, "gravity", g)
