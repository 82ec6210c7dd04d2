"""Env steps per second of quaddqn's ``QuadNavEnv`` beside a pybullet equivalent of one step.

Both fly one drone through Wobbles zone D (by default) at 2 m/s under random yaw-rate commands
(the ``yaw5`` set) held for a 0.2 s step, and render one 84x84, 90 deg depth frame a step, all
on one thread (pybullet's physics and TinyRenderer use one):

- quaddqn: ``QuadNavEnv`` as ``quaddqn bench env`` times it: 500 Hz physics (100 substeps) under
  the stochastic cascaded PID, collision every substep, the depth frame, rewards, episode ends,
  autoreset (a fresh random layout per episode); and, per drone, ``NavVectorEnv`` with 16
  drones stepped together (``--drones``);
- pybullet (DIRECT): the zone's scene exported by :func:`quaddqn.viz.mesh.scene_mesh` as OBJ,
  loaded as one static concave triangle-mesh collision shape and visual shape; the drone a
  sphere of the same radius and mass. Physics at 240 Hz (48 ``stepSimulation`` calls a step),
  each preceded by what gym-pybullet-drones does per physics step: read the state, a small
  attitude/altitude/speed controller in Python, four rotor forces and one yaw torque; each
  followed by ``getContactPoints`` against the scene (collision at every physics step); then
  one ``getCameraImage`` at 84x84 with the TinyRenderer along the body's x axis, its depth
  buffer turned into metres. A collision puts the drone back at its start.

The pybullet side is favourable to pybullet: its layout never changes (no mesh rebuilt per
episode), moving obstacles stand still, there are no reward or episode terms, no segmentation
mask is rendered, and its controller is simpler than quaddqn's. Each figure is the best of a
few windows, taken in alternation (so that other load on a shared machine falls on both)::

    .venv/bin/python benchmarks/bench_env_peers.py [--seconds 6] [--json FILE]

pybullet comes with the ``peers`` extra; without it the script says so and exits with code 3.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

from quaddqn import arena as arenas
from quaddqn.bench import report
from quaddqn.bench.env import BatchedEnvSteps, SingleEnvSteps
from quaddqn.env import ACTION_SETS, NavConfig
from quaddqn.sim import dynamics
from quaddqn.sim.raycast import Camera
from quaddqn.viz.mesh import scene_mesh

GRAVITY_M_S2 = 9.81
PHYSICS_HZ = 240.0


class BulletDrone:
    """One drone in a pybullet DIRECT world holding a quaddqn scene as a static mesh."""

    def __init__(self, scene, start: np.ndarray, yaw_rad: float, config: NavConfig) -> None:
        import pybullet

        self.p = p = pybullet
        self.client = p.connect(p.DIRECT)
        self.folder = tempfile.TemporaryDirectory()
        obj = str(Path(self.folder.name) / "scene.obj")
        scene_mesh(scene).export(obj)
        kw = {"physicsClientId": self.client}
        collision = p.createCollisionShape(
            p.GEOM_MESH, fileName=obj, flags=p.GEOM_FORCE_CONCAVE_TRIMESH, **kw
        )
        visual = p.createVisualShape(p.GEOM_MESH, fileName=obj, **kw)
        self.scene = p.createMultiBody(0.0, collision, visual, **kw)
        params = dynamics.GENERIC
        self.mass, self.arm = params.mass_kg, params.arm_m
        sphere = p.createCollisionShape(p.GEOM_SPHERE, radius=params.radius_m, **kw)
        self.start = start.tolist()
        self.start_orn = p.getQuaternionFromEuler([0.0, 0.0, yaw_rad])
        self.drone = p.createMultiBody(self.mass, sphere, -1, self.start, self.start_orn, **kw)
        p.setGravity(0.0, 0.0, -GRAVITY_M_S2, **kw)
        p.setTimeStep(1.0 / PHYSICS_HZ, **kw)
        self.substeps = round(PHYSICS_HZ * config.control_period_s)
        self.speed, self.altitude = config.forward_speed_m_s, float(start[2])
        self.camera = Camera()
        cam = self.camera
        self.projection = p.computeProjectionMatrixFOV(
            cam.vfov_deg, cam.width / cam.height, cam.near_m, cam.max_range_m
        )
        self.kw = kw
        self.collisions = 0

    def _control(self, yaw_rate_rad_s: float) -> None:
        """Rotor forces and yaw torque for the next physics step (a cascaded PD in Python)."""
        p, kw = self.p, self.kw
        pos, orn = p.getBasePositionAndOrientation(self.drone, **kw)
        vel, omega = p.getBaseVelocity(self.drone, **kw)
        roll, pitch, yaw = p.getEulerFromQuaternion(orn)
        c, s = math.cos(yaw), math.sin(yaw)
        forward, lateral = c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1]
        pitch_ref = max(min(0.3 * (self.speed - forward), 0.3), -0.3)
        roll_ref = max(min(0.3 * lateral, 0.3), -0.3)
        tilt = max(math.cos(roll) * math.cos(pitch), 0.5)
        thrust = self.mass * (GRAVITY_M_S2 + 4.0 * (self.altitude - pos[2]) - 3.0 * vel[2]) / tilt
        tau_x = 0.5 * (roll_ref - roll) - 0.08 * omega[0]
        tau_y = 0.5 * (pitch_ref - pitch) - 0.08 * omega[1]
        tau_z = 0.05 * (yaw_rate_rad_s - omega[2])
        quarter = thrust / 4.0
        rotors = (  # x-configuration mixer: (x, y) of each rotor and its force
            ((self.arm, 0.0), quarter - tau_y / (2 * self.arm)),
            ((-self.arm, 0.0), quarter + tau_y / (2 * self.arm)),
            ((0.0, self.arm), quarter - tau_x / (2 * self.arm)),
            ((0.0, -self.arm), quarter + tau_x / (2 * self.arm)),
        )
        for (x, y), force in rotors:
            p.applyExternalForce(self.drone, -1, [0.0, 0.0, force], [x, y, 0.0], p.LINK_FRAME, **kw)
        p.applyExternalTorque(self.drone, -1, [0.0, 0.0, tau_z], p.LINK_FRAME, **kw)

    def step(self, yaw_rate_rad_s: float) -> np.ndarray:
        """One control period of physics with contact checks, then the depth frame (H, W) m."""
        p, kw = self.p, self.kw
        for _ in range(self.substeps):
            self._control(yaw_rate_rad_s)
            p.stepSimulation(**kw)
            if p.getContactPoints(self.drone, self.scene, **kw):
                self.collisions += 1
                p.resetBasePositionAndOrientation(self.drone, self.start, self.start_orn, **kw)
                p.resetBaseVelocity(self.drone, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], **kw)
                break
        return self.depth()

    def depth(self) -> np.ndarray:
        """Planar depth (m) of the TinyRenderer frame along the body's x axis."""
        p, kw, cam = self.p, self.kw, self.camera
        pos, orn = p.getBasePositionAndOrientation(self.drone, **kw)
        m = p.getMatrixFromQuaternion(orn)
        forward, up = (m[0], m[3], m[6]), (m[2], m[5], m[8])
        target = [pos[i] + forward[i] for i in range(3)]
        view = p.computeViewMatrix(pos, target, up)
        _, _, _, zbuffer, _ = p.getCameraImage(
            cam.width,
            cam.height,
            view,
            self.projection,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            **kw,
        )
        near, far = cam.near_m, cam.max_range_m
        z = np.reshape(zbuffer, (cam.height, cam.width))
        return far * near / (far - (far - near) * z)


def alternate_best(works: dict, seconds: float, rounds: int = 3) -> dict[str, float]:
    """Units per second of each ``work()`` (returning units done): best of ``rounds`` windows of
    ``seconds / rounds``, the works taking turns window by window."""
    best = dict.fromkeys(works, 0.0)
    for work in works.values():
        work()  # compile, caches, first allocations
    for _ in range(rounds):
        for name, work in works.items():
            done, begin = 0, time.perf_counter()
            while (elapsed := time.perf_counter() - begin) < seconds / rounds:
                done += work()
            best[name] = max(best[name], done / elapsed)
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arena", default="wobbles")
    parser.add_argument("--zone", default="D")
    parser.add_argument("--seconds", type=float, default=6.0, help="Timed seconds per side.")
    parser.add_argument("--drones", type=int, default=16, help="Drones of the batched env.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="Also write figures here.")
    args = parser.parse_args()
    try:
        import pybullet  # noqa: F401
    except ImportError as exc:
        print(f"pybullet is not installed ({exc}); pip install '.[peers]'", file=sys.stderr)
        return 3

    numba.set_num_threads(1)
    result: dict = {"arena": args.arena, "zone": args.zone, "image": "84x84", "threads": 1}
    result["load_avg_1min_before"] = os.getloadavg()[0]
    config = NavConfig.from_dict({**NavConfig().to_dict(), "arena": args.arena, "zone": args.zone})
    zone = arenas.load(args.arena).zone(args.zone)
    rng = np.random.default_rng(args.seed)
    episode = arenas.sample_episode(zone, rng)
    bullet = BulletDrone(zone.scene, episode.start, episode.start_yaw_rad, config)
    yaw_rates = np.radians(ACTION_SETS[config.action_set].values_deg)
    commands = rng.choice(yaw_rates, 4096).tolist()
    state = {"next": 0}

    def bullet_steps(calls: int = 5) -> int:
        for _ in range(calls):
            state["next"] = (state["next"] + 1) % len(commands)
            bullet.step(commands[state["next"]])
        return calls

    def bullet_physics(calls: int = 5) -> int:
        for _ in range(calls):
            for _ in range(bullet.substeps):
                bullet._control(0.0)
                bullet.p.stepSimulation(**bullet.kw)
                bullet.p.getContactPoints(bullet.drone, bullet.scene, **bullet.kw)
        return calls

    def bullet_camera(calls: int = 5) -> int:
        for _ in range(calls):
            bullet.depth()
        return calls

    single = SingleEnvSteps(config, args.seed)
    batched = BatchedEnvSteps(config, args.drones, args.seed)
    rates = alternate_best(
        {"quaddqn": single, "quaddqn_batched": batched, "pybullet": bullet_steps,
         "pybullet_physics": bullet_physics, "pybullet_camera": bullet_camera},
        args.seconds,
    )  # fmt: skip
    result["quaddqn_steps_per_s"] = rates["quaddqn"]
    result["pybullet_steps_per_s"] = rates["pybullet"]
    result["quaddqn_over_pybullet"] = rates["quaddqn"] / rates["pybullet"]
    result["quaddqn_batched_steps_per_s"] = rates["quaddqn_batched"]
    result["quaddqn_batched_over_pybullet"] = rates["quaddqn_batched"] / rates["pybullet"]
    result["drones"] = args.drones
    result["pybullet_physics_only_steps_per_s"] = rates["pybullet_physics"]
    result["pybullet_camera_only_frames_per_s"] = rates["pybullet_camera"]
    result["pybullet_physics_hz"] = PHYSICS_HZ
    result["pybullet_substeps_per_step"] = bullet.substeps
    result["quaddqn_substeps_per_step"] = config.substeps
    result["mesh_triangles"] = len(scene_mesh(zone.scene).faces)
    result["pybullet_collisions"] = bullet.collisions
    result["quaddqn_episodes"] = single.episodes
    result["load_avg_1min_after"] = os.getloadavg()[0]
    report(result, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
