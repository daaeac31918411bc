"""dcaswarm sim package: headless pybullet validation of setpoint streams (see README).

``validate(plan, streams, ReplayOptions(...))`` replays the streams in a point-mass swarm and
returns a :class:`~sim.validate.ValidationReport`; ``monte_carlo`` repeats it under seeded
disturbances.
pybullet and matplotlib are imported only when a replay runs or figures are drawn.
"""

from sim.controller import ControllerGains
from sim.disturbances import Disturbances
from sim.errors import PhysicsBackendError, ReplayInputError, SimError
from sim.monte_carlo import monte_carlo
from sim.replay import ReplayMode, ReplayOptions, SimRun, replay
from sim.validate import ValidationReport, validate

__all__ = [
    "ControllerGains",
    "Disturbances",
    "PhysicsBackendError",
    "ReplayInputError",
    "ReplayMode",
    "ReplayOptions",
    "SimError",
    "SimRun",
    "ValidationReport",
    "monte_carlo",
    "replay",
    "validate",
]
