"""The pybullet side of a replay: one DIRECT client holding one sphere per vehicle.

Spheres have radius d/2 and the scenario's masses, no damping, no sleeping, and collision group
and mask 0 so that they pass through each other (``getClosestPoints`` still measures them: it
ignores collision filters).
"""

from __future__ import annotations

import numpy as np

from sim.controller import GRAVITY_M_S2
from sim.errors import PhysicsBackendError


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
    ) -> None:
        import pybullet

        self.pb = pybullet
        try:
            # (connect writes pybullet's build-time banner to stderr, never to stdout)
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

    def close(self) -> None:
        try:
            self.pb.disconnect(physicsClientId=self.cid)
        except self.pb.error:  # pragma: no cover
            pass
