"""A camera of our own on any arm: it frames the whole arm, whatever cameras the model has or lacks.

The model's own cameras are never needed (a third-party arm names them as it
likes, or has none). `tracking_camera` points MuJoCo's free camera at the
centre of the box around the moving bodies' geoms (and the first joint, where
the arm stands) in the state being drawn, from far enough that a sphere
around that box fills the view: the arm stays in frame however it moves. The
distance is set once from the arm's extent at the pose (`ArmView`), so
frames of one experiment share a scale. A model camera can still be chosen
by name (`camera_id`). `osc_env.arm.load.load_mjcf` adds a light to a model
that has none (MuJoCo's headlight alone draws a dark arm).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

#: The view direction (degrees): from the front-left, a little above, as the shipped arms' side camera.
AZIMUTH, ELEVATION = 135.0, -20.0


def camera_id(model: mujoco.MjModel, name: str) -> int:
    """The id of the model's camera `name`, or a ValueError listing the model's cameras."""
    if not isinstance(name, str):
        raise ValueError(f"camera must be the name of one of the model's cameras (a string), got {name!r}")
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if i < 0:
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in range(model.ncam)]
        raise ValueError(f"the model has no camera {name!r}; its cameras are {[c for c in names if c]}")
    return int(i)


def arm_box(model: mujoco.MjModel, data: mujoco.MjData, body_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The (low, high) corners of the box around the moving bodies' geoms and the first joint, in `data`'s state."""
    moving = np.isin(model.geom_bodyid, body_ids) & (model.geom_type != mujoco.mjtGeom.mjGEOM_PLANE)
    centres = np.array(data.geom_xpos[moving]).reshape(-1, 3)
    radii = np.array(model.geom_rbound[moving])[:, None]
    points = [centres - radii, centres + radii, data.xipos[body_ids], data.xanchor[:1]]
    allp = np.concatenate(points)
    return allp.min(axis=0), allp.max(axis=0)


class ArmView:
    """Frames of an arm from our tracking camera, or from one of the model's cameras.

    Args:
        model: the compiled arm (its offscreen buffer is enlarged to the frame size if needed).
        body_ids: the moving bodies.
        pose: the joint angles that set the camera's distance (the upright pose).
        camera: None for our tracking camera, or the name of a model camera.
    """

    def __init__(
        self, model: mujoco.MjModel, body_ids: np.ndarray, pose: np.ndarray, camera: str | None = None
    ) -> None:
        self.model = model
        self.body_ids = np.asarray(body_ids)
        self.fixed = None if camera is None else camera_id(model, camera)
        data = mujoco.MjData(model)
        data.qpos[:] = pose
        mujoco.mj_forward(model, data)
        low, high = arm_box(model, data, self.body_ids)
        radius = 0.5 * float(np.linalg.norm(high - low))
        half_fov = math.radians(float(model.vis.global_.fovy)) / 2
        self.distance = 1.15 * max(radius, 1e-3) / math.sin(half_fov)

    def camera(self, data: mujoco.MjData) -> mujoco.MjvCamera | int:
        """The camera for `data`'s state (after mj_forward): ours, pointed at the arm's box, or the chosen id."""
        if self.fixed is not None:
            return self.fixed
        low, high = arm_box(self.model, data, self.body_ids)
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = 0.5 * (low + high)
        cam.distance = self.distance
        cam.azimuth, cam.elevation = AZIMUTH, ELEVATION
        return cam
