"""Pinhole geometry of the table camera: robot frame <-> pixels + depth.

Conventions (shared by the simulator, the recorded sidecars and the grounding model):

* Robot frame: metres, x forward, y left, z up; the table top is the plane ``z = 0``.
* Camera frame: OpenCV style, x to image right, y to image down, z along the optical axis.
  ``Camera.camera_to_robot`` maps camera coordinates to robot coordinates.
* Pixels ``(u, v)``: continuous image coordinates, u to the right (columns), v down (rows),
  OpenCV style: the centre of pixel ``[row j, column i]`` is ``(u, v) = (i, j)``.
* Depth: metres along the optical axis (the camera-frame z), as a Kinect reports it;
  ``0`` marks an invalid pixel in a depth image.

With :func:`avgcli.manifest.paper.default_camera` the camera looks straight down from 1 m above
the table at ``(x, y) = (0.6, 0)``; image right is the robot's -y, image down the robot's -x,
and one pixel covers about 2.7 mm of table.

Everything is plain numpy, vectorised over N points; :func:`project` and
:func:`pixel_to_robot` are exact inverses (up to float rounding).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from avgcli.manifest.schema import Camera

__all__ = [
    "camera_to_robot_matrix",
    "depth_to_points",
    "intrinsics",
    "metres_per_pixel",
    "pixel_grid",
    "pixel_rays",
    "pixel_to_robot",
    "project",
    "robot_to_camera_matrix",
    "table_depth",
    "table_depth_image",
    "visible_table_region",
]


def camera_to_robot_matrix(camera: Camera) -> np.ndarray:
    """The 4x4 homogeneous transform camera frame -> robot frame (metres), float64."""
    return np.asarray(camera.camera_to_robot, dtype=np.float64)


def robot_to_camera_matrix(camera: Camera) -> np.ndarray:
    """The 4x4 homogeneous transform robot frame -> camera frame (metres), float64."""
    return np.linalg.inv(camera_to_robot_matrix(camera))


def intrinsics(camera: Camera) -> np.ndarray:
    """The 3x3 intrinsic matrix ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (pixels)."""
    return np.array(
        [[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]],
        dtype=np.float64,
    )


def project(camera: Camera, xyz_robot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project robot-frame points into the image.

    Args:
        camera: the camera.
        xyz_robot: ``(N, 3)`` (or ``(3,)``) points in the robot frame, metres.

    Returns:
        ``uv``: ``(N, 2)`` float64 pixel coordinates ``(u, v)``;
        ``depth``: ``(N,)`` float64 metres along the optical axis (negative = behind the camera,
        for which ``uv`` is meaningless).
    """
    p = np.asarray(xyz_robot, dtype=np.float64).reshape(-1, 3)
    m = robot_to_camera_matrix(camera)
    pc = p @ m[:3, :3].T + m[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = camera.fx * pc[:, 0] / z + camera.cx
        v = camera.fy * pc[:, 1] / z + camera.cy
    return np.stack([u, v], axis=1), z


def pixel_rays(camera: Camera, uv: np.ndarray) -> np.ndarray:
    """Camera-frame rays through pixels, scaled to unit depth.

    Args:
        uv: ``(N, 2)`` pixel coordinates.

    Returns:
        ``(N, 3)`` float64 camera-frame vectors ``((u - cx) / fx, (v - cy) / fy, 1)``: the point
        at depth ``d`` on the ray is ``d`` times the vector.
    """
    q = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    x = (q[:, 0] - camera.cx) / camera.fx
    y = (q[:, 1] - camera.cy) / camera.fy
    return np.stack([x, y, np.ones_like(x)], axis=1)


def pixel_to_robot(camera: Camera, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Back-project pixels with known depth into the robot frame (inverse of :func:`project`).

    Args:
        uv: ``(N, 2)`` pixel coordinates (e.g. a box centre).
        depth: ``(N,)`` metres along the optical axis (e.g. read from the depth image there).

    Returns:
        ``(N, 3)`` float64 robot-frame points, metres.
    """
    rays = pixel_rays(camera, uv)
    d = np.asarray(depth, dtype=np.float64).reshape(-1)
    if d.size == 1 and rays.shape[0] != 1:
        d = np.full(rays.shape[0], float(d[0]))
    pc = rays * d[:, None]
    m = camera_to_robot_matrix(camera)
    return pc @ m[:3, :3].T + m[:3, 3]


def table_depth(camera: Camera, uv: np.ndarray, table_z: float = 0.0) -> np.ndarray:
    """Depth at which the rays through ``uv`` meet the horizontal plane ``z = table_z``.

    Args:
        uv: ``(N, 2)`` pixel coordinates.
        table_z: height of the plane in the robot frame, metres (0 = the table top).

    Returns:
        ``(N,)`` float64 metres along the optical axis; ``inf`` where a ray misses the plane
        (parallel to it or pointing away).
    """
    rays = pixel_rays(camera, uv)
    m = camera_to_robot_matrix(camera)
    # robot z of the point at depth d: m[2,:3] . (d * ray) + m[2,3] = table_z
    dz = rays @ m[2, :3]
    with np.errstate(divide="ignore", invalid="ignore"):
        d = (table_z - m[2, 3]) / dz
    return np.where(d > 0, d, np.inf)


def pixel_grid(camera: Camera) -> np.ndarray:
    """Pixel centres of the whole image: ``(H * W, 2)`` float64 ``(u, v)``, row-major."""
    vv, uu = np.mgrid[0 : camera.height, 0 : camera.width]
    return np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float64)


@lru_cache(maxsize=16)
def _table_depth_image_cached(camera_json: str, table_z: float) -> np.ndarray:
    camera = Camera.model_validate_json(camera_json)
    d = table_depth(camera, pixel_grid(camera), table_z).reshape(camera.height, camera.width)
    out = d.astype(np.float32)
    out.setflags(write=False)
    return out


def table_depth_image(camera: Camera, table_z: float = 0.0) -> np.ndarray:
    """Depth image of the empty table: ``(H, W)`` float32 metres (read-only, cached; copy it)."""
    return _table_depth_image_cached(camera.model_dump_json(), float(table_z))


def depth_to_points(camera: Camera, depth: np.ndarray) -> np.ndarray:
    """Back-project a whole depth image.

    Args:
        depth: ``(H, W)`` metres along the optical axis (0 = invalid).

    Returns:
        ``(H, W, 3)`` float64 robot-frame points; invalid pixels are NaN.
    """
    h, w = depth.shape
    d = depth.astype(np.float64).ravel()
    pts = pixel_to_robot(camera, pixel_grid(camera), d).reshape(h, w, 3)
    pts[(depth <= 0) | ~np.isfinite(depth)] = np.nan
    return pts


def metres_per_pixel(camera: Camera, depth: float) -> float:
    """Size of one pixel (geometric mean of both axes) on a fronto-parallel plane at ``depth``."""
    return float(depth / np.sqrt(camera.fx * camera.fy))


def visible_table_region(
    camera: Camera, table_z: float = 0.0
) -> tuple[float, float, float, float]:
    """Robot-frame bounding rectangle of the plane ``z = table_z`` seen by the camera.

    Returns:
        ``(x_min, x_max, y_min, y_max)`` in metres, from the four image corners
        (``(0.25, 0.95, -0.35, 0.35)`` for the default camera on the table).
    """
    w, h = camera.width, camera.height
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
    d = table_depth(camera, corners, table_z)
    if not np.all(np.isfinite(d)):
        raise ValueError("the camera does not see the table plane in all four image corners")
    p = pixel_to_robot(camera, corners, d)
    return float(p[:, 0].min()), float(p[:, 0].max()), float(p[:, 1].min()), float(p[:, 1].max())


def scaled_camera(cam: Camera, width: int) -> Camera:
    """``cam`` at ``width`` pixels across (height in proportion): the same pose and field of
    view, so fx, fy, cx, cy scale with the image."""
    k = width / cam.width
    return cam.model_copy(
        update={
            "width": width,
            "height": max(1, round(cam.height * k)),
            "fx": cam.fx * k,
            "fy": cam.fy * k,
            "cx": cam.cx * k,
            "cy": cam.cy * k,
        }
    )
