"""What a driver must offer to be calibrated: :class:`CalibrationRig`.

A driver supports ``avg calibrate`` when it has these members (structural typing: it need
not inherit from anything). The ``ur`` driver provides them; ``sim`` and ``replay`` do not.
Drivers stay unaware of calibration except through :meth:`CalibrationRig.attach_tool`, the
twin's hook to draw what the hand holds.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from avgcli.drivers.base import Frame

__all__ = ["MEMBERS", "CalibrationRig", "ToolRender", "is_calibration_rig"]

#: ``render(rgb, depth, T_base_tcp, T_base_cam, K)``: draws the held tool into a capture in place.
ToolRender = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


@runtime_checkable
class CalibrationRig(Protocol):
    """An arm that moves a hand-held board in view of a fixed camera (eye-to-hand)."""

    def tcp_pose(self) -> np.ndarray:
        """The measured ``(4, 4)`` TCP -> robot base transform (``T_base_tcp``), metres."""
        ...

    def move_tcp(self, pose: np.ndarray) -> None:
        """Move the TCP to ``pose`` (``(4, 4)`` ``T_base_tcp``) and wait until it is there.

        Raises:
            DriverError: the pose breaks a limit (raised before anything moves, naming the
                limit) or the arm faulted while moving.
        """
        ...

    def capture(self) -> Frame:
        """One RGB-D frame of the fixed camera."""
        ...

    def camera_intrinsics(self) -> Any:
        """``(fx, fy, cx, cy, width, height)`` of the colour images :meth:`capture` returns
        (pixels, undistorted), as a tuple or a mapping with those keys."""
        ...

    def attach_tool(self, render: ToolRender | None) -> None:
        """Twin only: call ``render(rgb, depth, T_base_tcp, T_base_cam, K)`` on every
        capture, with the twin's true poses, to draw the held board; ``None`` detaches it."""
        ...

    @property
    def twin_camera_to_robot(self) -> np.ndarray | None:
        """The twin's true ``(4, 4)`` camera -> base transform; ``None`` on a real rig."""
        ...


#: The members a rig must have.
MEMBERS = (
    "tcp_pose",
    "move_tcp",
    "capture",
    "camera_intrinsics",
    "attach_tool",
    "twin_camera_to_robot",
)


def is_calibration_rig(obj: Any) -> bool:
    """Whether ``obj`` is a :class:`CalibrationRig`.

    ``isinstance`` on a runtime protocol (Python 3.11) reads every member, properties
    included, so a driver whose ``twin_camera_to_robot`` cannot be read before ``connect()``
    would look incapable; the members are therefore also looked up without running them.
    """
    if isinstance(obj, CalibrationRig):
        return True
    return all(inspect.getattr_static(obj, name, None) is not None for name in MEMBERS)
