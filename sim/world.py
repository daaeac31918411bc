"""The pybullet side of a replay: one DIRECT client holding one sphere per vehicle.

Spheres have radius d/2 and the scenario's masses, no damping, no sleeping, and collision group
and mask 0 so that they pass through each other (``getClosestPoints`` still measures them: it
ignores collision filters). The scenario's obstacles, if given, are static bodies of the same
world (:mod:`sim.obstacle_bodies`), also without collision response.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from types import ModuleType

import numpy as np

from planner.obstacle_geometry import ConvexObstacle
from sim.controller import GRAVITY_M_S2
from sim.errors import PhysicsBackendError
from sim.obstacle_bodies import ObstacleBody, add_obstacles, centre_distance


def load_pybullet() -> ModuleType:
    """``pybullet``, imported with its build-time banner (which its C module writes straight
    to file descriptor 2 on import) kept off the user's terminal; later calls return the
    imported module. Everything pybullet writes afterwards still reaches stderr."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    return pybullet


class World:
    """The pybullet client and its spheres."""

    def __init__(
        self,
        masses: np.ndarray,
        radius: float,
        p0: np.ndarray,
        v0: np.ndarray,
        physics_hz: float,
        gravity: bool,
        obstacles: Sequence[ConvexObstacle] = (),
    ) -> None:
        pybullet = load_pybullet()
        self.pb = pybullet
        self.radius = radius
        try:
            self.cid = pybullet.connect(pybullet.DIRECT)
        except pybullet.error as err:  # pragma: no cover - backend failure
            raise PhysicsBackendError("connect", str(err)) from err
        if self.cid < 0:  # pragma: no cover
            raise PhysicsBackendError("connect", "no client")
        try:
            kw = {"physicsClientId": self.cid}
            pybullet.setPhysicsEngineParameter(fixedTimeStep=1.0 / physics_hz, numSubSteps=1, **kw)
            pybullet.setGravity(0.0, 0.0, -GRAVITY_M_S2 if gravity else 0.0, **kw)
            shape = pybullet.createCollisionShape(pybullet.GEOM_SPHERE, radius=radius, **kw)
            self.bodies = []
            for i in range(len(masses)):
                b = pybullet.createMultiBody(
                    baseMass=float(masses[i]),
                    baseCollisionShapeIndex=shape,
                    basePosition=p0[i].tolist(),
                    **kw,
                )
                pybullet.changeDynamics(
                    b,
                    -1,
                    linearDamping=0.0,
                    angularDamping=0.0,
                    activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING,
                    **kw,
                )
                pybullet.setCollisionFilterGroupMask(b, -1, 0, 0, **kw)
                pybullet.resetBaseVelocity(b, v0[i].tolist(), [0.0, 0.0, 0.0], **kw)
                self.bodies.append(b)
            self.obstacles: list[ObstacleBody] = add_obstacles(pybullet, self.cid, obstacles)
        except pybullet.error as err:  # pragma: no cover
            self.close()
            raise PhysicsBackendError("setup", str(err)) from err

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        pb, cid = self.pb, self.cid
        pos = np.array(
            [pb.getBasePositionAndOrientation(b, physicsClientId=cid)[0] for b in self.bodies]
        )
        vel = np.array([pb.getBaseVelocity(b, physicsClientId=cid)[0] for b in self.bodies])
        return pos, vel

    def step(self, forces: np.ndarray, pos: np.ndarray) -> None:
        pb, cid = self.pb, self.cid
        for b, f, p in zip(self.bodies, forces.tolist(), pos.tolist(), strict=True):
            pb.applyExternalForce(b, -1, f, p, pb.WORLD_FRAME, physicsClientId=cid)
        pb.stepSimulation(physicsClientId=cid)

    def centre_distance(self, i: int, j: int, around_m: float, radius: float) -> float | None:
        cutoff = max(around_m - 2 * radius, 0.0) + 1.0
        pts = self.pb.getClosestPoints(
            self.bodies[i], self.bodies[j], cutoff, physicsClientId=self.cid
        )
        if not pts:
            return None
        return float(min(pt[8] for pt in pts)) + 2 * radius

    def place(self, positions_m: np.ndarray) -> None:
        """Put the spheres at ``positions_m`` (N, 3) [m] (to re-measure recorded samples once
        the flight is over; velocities are left as they are)."""
        pb, cid = self.pb, self.cid
        for b, p in zip(self.bodies, positions_m.tolist(), strict=True):
            pb.resetBasePositionAndOrientation(b, p, [0.0, 0.0, 0.0, 1.0], physicsClientId=cid)

    def obstacle_distance(self, i: int, o: int, around_m: float) -> float | None:
        """pybullet's signed distance of sphere ``i``'s centre to obstacle ``o`` [m] (see
        :func:`sim.obstacle_bodies.centre_distance`; ``around_m`` sizes the cut-off)."""
        return centre_distance(
            self.pb, self.cid, self.bodies[i], self.radius, self.obstacles[o], around_m
        )

    def close(self) -> None:
        try:
            self.pb.disconnect(physicsClientId=self.cid)
        except self.pb.error:  # pragma: no cover
            pass
