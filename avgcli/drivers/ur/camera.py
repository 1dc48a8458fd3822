"""The camera part of the ``ur`` driver: RGB-D registered to colour, depth in metres.

Backends (``--driver-opt camera=...``), each with a static ``find()`` listing the devices it
sees (serials and resolutions) and ``intrinsics()`` read from the device:

* ``realsense``: Intel RealSense via pyrealsense2, depth aligned to colour (``rs.align``).
* ``k4a``: Azure Kinect via pyk4a (the ``pyk4a-bundle`` wheel carries the SDK),
  ``transformed_depth`` (depth in the colour camera's geometry).
* ``opencv``: any ``cv2.VideoCapture`` RGB camera; depth is the calibrated table plane
  (where the manifest's ``camera_to_robot`` says the table is), so pixels on objects get the
  table's depth: good enough for bottles whose grasp height the driver knows.
* ``twin``: the simulator's renderer (:func:`avgcli.drivers.sim.render.render`) of the twin
  world from the twin camera's pose; a tool callback can draw what the hand holds.

Depth is float32 metres along the optical axis, 0 where there is no reading.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import Any

import numpy as np

from avgcli.drivers.base import DriverError
from avgcli.drivers.ur.twin import TwinWorld
from avgcli.manifest.schema import Camera

#: ``render(rgb, depth, T_base_tcp, T_base_cam, K)``: draws in place what the hand holds.
ToolRender = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


def _missing(lib: str, backend: str) -> DriverError:
    return DriverError(
        f"ur: camera={backend} needs {lib}; run: pip install -e '.[ur]' "
        "(or --driver-opt camera=twin)"
    )


class CameraPart(abc.ABC):
    kind = "camera"
    #: Whether ``read()``'s depth is measured (False: the table plane stands in for it, so a
    #: place target cannot be checked against it).
    measures_depth = True

    def connect(self, timeout: float) -> None:  # noqa: B027 - optional for a backend
        """Open the device."""

    def disconnect(self) -> None:  # noqa: B027
        """Release; must not raise."""

    @abc.abstractmethod
    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """``rgb`` (H, W, 3) uint8 and ``depth`` (H, W) float32 metres (0 = no reading)."""

    @abc.abstractmethod
    def intrinsics(self) -> dict[str, float]:
        """``width, height, fx, fy, cx, cy`` (pixels) as the device reports them."""

    @staticmethod
    def find() -> list[dict[str, Any]]:
        """Devices this backend can open (empty when its library is missing)."""
        return []


class TwinCamera(CameraPart):
    """Renders the twin world as the ``sim`` driver does; ``tool`` draws the held board."""

    kind = "twin"

    def __init__(
        self,
        world: TwinWorld,
        style: str = "default",
        tcp_pose: Callable[[], np.ndarray] | None = None,
    ) -> None:
        self.world, self.style, self.tcp_pose = world, style, tcp_pose
        self.tool: ToolRender | None = None

    def _camera(self) -> Camera:
        if self.world.camera is None:
            raise DriverError("ur twin: the data set has no camera settings; add `camera` to it")
        return self.world.camera

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        from avgcli.camera import camera_to_robot_matrix, intrinsics
        from avgcli.drivers.sim.render import RenderStyle, render
        from avgcli.layout import Layout
        from avgcli.seeding import stable_seed

        cam = self._camera()
        w = self.world
        layout = w.layout
        if layout is None:
            layout = Layout(scene_type=0, objects=[], image_size=(cam.width, cam.height))
        rng = np.random.default_rng(stable_seed(w.scene_seed, "capture", w.version))
        style = RenderStyle.clean() if self.style == "clean" else None
        rgb, depth = render(layout, cam, rng, style=style)
        if self.tool is not None and self.tcp_pose is not None:
            self.tool(rgb, depth, self.tcp_pose(), camera_to_robot_matrix(cam), intrinsics(cam))
        return rgb, depth

    def intrinsics(self) -> dict[str, float]:
        c = self._camera()
        return {"width": c.width, "height": c.height, "fx": c.fx, "fy": c.fy, "cx": c.cx,
                "cy": c.cy}


class RealsenseCamera(CameraPart):
    """Intel RealSense (pyrealsense2), colour + depth aligned to colour."""

    kind = "realsense"

    def __init__(self, width: int, height: int, serial: str | None = None, fps: int = 30,
                 rs_module: Any = None) -> None:
        self.width, self.height, self.serial, self.fps = width, height, serial, fps
        self._rs = rs_module
        self.pipe: Any = None

    def _lib(self) -> Any:
        if self._rs is None:
            try:
                import pyrealsense2 as rs
            except ImportError as e:
                raise _missing("pyrealsense2", "realsense") from e
            self._rs = rs
        return self._rs

    @staticmethod
    def find() -> list[dict[str, Any]]:
        try:
            import pyrealsense2 as rs
        except ImportError:
            return []
        out = []
        for dev in rs.context().query_devices():
            out.append({"backend": "realsense",
                        "name": dev.get_info(rs.camera_info.name),
                        "serial": dev.get_info(rs.camera_info.serial_number)})
        return out

    def connect(self, timeout: float) -> None:
        rs = self._lib()
        cfg = rs.config()
        if self.serial:
            cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        self.pipe = rs.pipeline()
        try:
            profile = self.pipe.start(cfg)
        except RuntimeError as e:
            self.pipe = None
            raise DriverError(f"ur: cannot start the RealSense camera: {e}") from e
        self.depth_scale = profile.get_device().first_depth_sensor().get_depth_scale()
        self.align = rs.align(rs.stream.color)
        self._profile = profile
        self._timeout_ms = int(timeout * 1000)

    def disconnect(self) -> None:
        if self.pipe is not None:
            try:
                self.pipe.stop()
            except Exception:  # already stopped
                pass
        self.pipe = None

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        if self.pipe is None:
            raise DriverError("ur: the camera is not connected")
        try:
            frames = self.align.process(self.pipe.wait_for_frames(self._timeout_ms))
        except RuntimeError as e:
            raise DriverError(f"ur: no frame from the RealSense camera: {e}") from e
        rgb = np.asanyarray(frames.get_color_frame().get_data()).copy()
        raw = np.asanyarray(frames.get_depth_frame().get_data())
        return rgb, (raw.astype(np.float32) * np.float32(self.depth_scale))

    def intrinsics(self) -> dict[str, float]:
        rs = self._lib()
        i = self._profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        return {"width": i.width, "height": i.height, "fx": i.fx, "fy": i.fy, "cx": i.ppx,
                "cy": i.ppy}


class K4aCamera(CameraPart):
    """Azure Kinect (pyk4a): colour + depth transformed to the colour camera."""

    kind = "k4a"

    def __init__(self, device: int = 0, k4a_module: Any = None) -> None:
        self.device = device
        self._k4a = k4a_module
        self.dev: Any = None

    def _lib(self) -> Any:
        if self._k4a is None:
            try:
                import pyk4a
            except ImportError as e:
                raise _missing("pyk4a (pyk4a-bundle)", "k4a") from e
            self._k4a = pyk4a
        return self._k4a

    @staticmethod
    def find() -> list[dict[str, Any]]:
        try:
            import pyk4a
        except ImportError:
            return []
        n = pyk4a.connected_device_count()
        return [{"backend": "k4a", "device": i} for i in range(n)]

    def connect(self, timeout: float) -> None:
        k4a = self._lib()
        cfg = k4a.Config(color_resolution=k4a.ColorResolution.RES_720P,
                         depth_mode=k4a.DepthMode.NFOV_UNBINNED, synchronized_images_only=True)
        self.dev = k4a.PyK4A(cfg, device_id=self.device)
        try:
            self.dev.start()
        except Exception as e:  # pyk4a raises its own K4AException
            self.dev = None
            raise DriverError(f"ur: cannot start the Azure Kinect #{self.device}: {e}") from e
        self._timeout = timeout

    def disconnect(self) -> None:
        if self.dev is not None:
            try:
                self.dev.stop()
            except Exception:  # already stopped
                pass
        self.dev = None

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        if self.dev is None:
            raise DriverError("ur: the camera is not connected")
        cap = self.dev.get_capture(timeout=int(self._timeout * 1000))
        bgra = cap.color
        rgb = np.ascontiguousarray(bgra[:, :, 2::-1])
        depth = cap.transformed_depth.astype(np.float32) / np.float32(1000.0)
        return rgb, depth

    def intrinsics(self) -> dict[str, float]:
        k4a = self._lib()
        m = self.dev.calibration.get_camera_matrix(k4a.CalibrationType.COLOR)
        h, w = self.dev.get_capture().color.shape[:2]
        return {"width": w, "height": h, "fx": float(m[0, 0]), "fy": float(m[1, 1]),
                "cx": float(m[0, 2]), "cy": float(m[1, 2])}


class OpenCVCamera(CameraPart):
    """An RGB camera through ``cv2.VideoCapture``; depth from the calibrated table plane.

    There is no device intrinsic matrix to read: the manifest's ``camera`` block (from
    ``avg calibrate``) is the source, so ``intrinsics()`` returns it.
    """

    kind = "opencv"
    measures_depth = False

    def __init__(self, index: int | str, camera: Camera | None, table_z: float = 0.0,
                 capture_factory: Callable[[Any], Any] | None = None) -> None:
        self.index, self.camera, self.table_z = index, camera, table_z
        self._factory = capture_factory
        self.cap: Any = None

    @staticmethod
    def find(max_index: int = 4) -> list[dict[str, Any]]:
        import cv2

        out = []
        for i in range(max_index):
            cap = cv2.VideoCapture(i)
            try:
                if cap.isOpened():
                    out.append({"backend": "opencv", "index": i,
                                "width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                                "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))})
            finally:
                cap.release()
        return out

    def connect(self, timeout: float) -> None:
        import cv2

        if self.camera is None:
            raise DriverError("ur: camera=opencv needs the manifest's camera block for depth")
        factory = self._factory or cv2.VideoCapture
        self.cap = factory(self.index)
        if not self.cap.isOpened():
            raise DriverError(f"ur: cv2.VideoCapture({self.index!r}) did not open")
        self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.camera.width)
        self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.camera.height)

    def disconnect(self) -> None:
        if self.cap is not None:
            self.cap.release()
        self.cap = None

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        from avgcli.camera import table_depth_image

        if self.cap is None or self.camera is None:
            raise DriverError("ur: the camera is not connected")
        ok, bgr = self.cap.read()
        if not ok or bgr is None:
            raise DriverError(f"ur: no frame from cv2.VideoCapture({self.index!r})")
        c = self.camera
        if bgr.shape[:2] != (c.height, c.width):
            bgr = cv2.resize(bgr, (c.width, c.height), interpolation=cv2.INTER_AREA)
        depth = np.array(table_depth_image(c, self.table_z), dtype=np.float32)
        depth[~np.isfinite(depth)] = 0.0
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth

    def intrinsics(self) -> dict[str, float]:
        if self.camera is None:
            raise DriverError("ur: camera=opencv needs the manifest's camera block")
        c = self.camera
        return {"width": c.width, "height": c.height, "fx": c.fx, "fy": c.fy, "cx": c.cx,
                "cy": c.cy}
