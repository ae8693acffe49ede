"""In-hand re-observation at the approach pose (``holistic-plus``; the paper's future work).

The paper traces its real robot's execution collisions to the model: "the AdTree model might miss
some small branches, or branches occluded by others ... This issue can be addressed by local
observation with an in-hand camera". Takes the world execution collides against (the true tree),
the robot's configuration at the approach pose and the planning model; gives the points of one
depth frame from a ToF camera on the pruner (the simulator's ray-cast ToF model,
``prune_data.synth.sensors.tof_frame``) and, of those, the wood the model lacks: the centres of
the 2 cm voxels of points farther than 1.5 cm from every model capsule that hold at least 8
points (the rule of ``trees.leftover_points``), which the method adds to its model as spheres.

The camera is a close-range ToF (``IN_HAND_TOF``: 224 x 172 px, 62 x 45 deg, 0.1-4 m, the class
of a pmd pico flexx), mounted ``T_TCP_CAMERA`` on the pruner, looking along the approach axis; the
Azure Kinect of the scans sees nothing nearer than 0.5 m, and the cut is 12 cm from the approach pose.

Usage::

    cam = InHandCamera()
    points_world = cam.frame(ray_cast_scene(true_world), robot.tcp_pose(q_a, T_world_base)[0], seed=7)
    missing = missing_wood(points_world, planning_world)     # (K, 3) sphere centres
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from prune_data.synth.sensors import ToFConfig

IN_HAND_TOF = ToFConfig(width=224, height=172, fov_h_deg=62.0, fov_v_deg=45.0, min_range_m=0.1, max_range_m=4.0,
                        noise_base_m=0.001, noise_per_m2=0.002)
T_TCP_CAMERA = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.04], [0.0, 0.0, 1.0, -0.10], [0.0, 0.0, 0.0, 1.0]])
"""The camera 10 cm behind the TCP and 4 cm to the side of the jaw's plane, its optical axis (z)
along the TCP's approach axis (camera x right, y down, z forward, as ``tof_frame`` takes it)."""
MISSING_M = 0.015
MISSING_VOXEL_M = 0.02
MISSING_MIN_POINTS = 8
OBSERVED_WITHIN_M = 0.5
"""Only wood this near the cut is added: the approach corridor, not the far crown the camera sees."""


def ray_cast_scene(world):
    """The simulator's ray-casting scene of a world's capsules (closed tapered cylinders), or None
    for a world without any."""
    from prune_data.synth.mesh import TriMesh, cylinders
    from prune_data.synth.sensors import PART_TREE, Scene

    caps = world.capsules
    if len(caps) == 0:
        return None
    verts, tris = cylinders(caps[:, :3], caps[:, 3:6], caps[:, 6], caps[:, 7], sides=10)
    return Scene([(TriMesh(verts, tris, np.full(len(tris), -1)), PART_TREE)])


@dataclass(frozen=True)
class InHandCamera:
    tof: ToFConfig = IN_HAND_TOF
    T_tcp_camera: np.ndarray = field(default_factory=lambda: T_TCP_CAMERA.copy())

    def frame(self, scene, T_world_tcp: np.ndarray, *, seed: int) -> np.ndarray:
        """(N, 3) world points of one depth frame of ``scene`` (:func:`ray_cast_scene`) from the
        camera at the TCP pose ``T_world_tcp`` (noise, range limits and flying pixels as the
        simulator makes them)."""
        from prune_data.io import depth_to_points
        from prune_data.synth.sensors import tof_frame

        if scene is None:
            return np.zeros((0, 3))
        T_world_camera = np.asarray(T_world_tcp, np.float64) @ self.T_tcp_camera
        depth, _, _, _ = tof_frame(scene, T_world_camera, self.tof, np.random.default_rng(seed))
        p_cam = depth_to_points(depth, self.tof.intrinsics())
        return p_cam @ T_world_camera[:3, :3].T + T_world_camera[:3, 3]


def missing_wood(points_world: np.ndarray, model, cut_point_m: np.ndarray) -> np.ndarray:
    """(K, 3) centres of the 2 cm voxels, within ``OBSERVED_WITHIN_M`` of the cut, of the points
    that lie farther than 1.5 cm from every capsule of ``model`` and hold at least 8 of them."""
    from prune_data.geometry import voxel_downsample

    p = np.asarray(points_world, np.float64).reshape(-1, 3)
    p = p[np.linalg.norm(p - np.asarray(cut_point_m), axis=1) <= OBSERVED_WITHIN_M]
    if len(p) == 0:
        return np.zeros((0, 3))
    far = p[model.distances_m(p) > MISSING_M]
    if len(far) == 0:
        return np.zeros((0, 3))
    centres, inverse = voxel_downsample(far, MISSING_VOXEL_M)
    return centres[np.bincount(inverse) >= MISSING_MIN_POINTS]
