"""Eye-to-hand calibration of the table camera with a hand-held ChArUco board.

The library behind ``avg calibrate`` (see docs/calibrate.md): :mod:`.board` (the board),
:mod:`.render` (drawing it into a twin camera's images), :mod:`.plan` (where to hold it),
:mod:`.detect` (finding it, PnP), :mod:`.solve` (the hand-eye solve), :mod:`.rig` (what a
driver must offer). Nothing here moves hardware or touches a manifest; the pipeline step
:mod:`avgcli.pipeline.calibrate` does.
"""

from avgcli.calibrate.board import BoardSpec, parse_board
from avgcli.calibrate.detect import BoardDetection, detect_board
from avgcli.calibrate.plan import PosePlan, Workspace, parse_workspace, plan_poses
from avgcli.calibrate.render import BoardRenderer, board_mount
from avgcli.calibrate.rig import CalibrationRig, ToolRender, is_calibration_rig
from avgcli.calibrate.solve import METHODS, HandEyeResult, rotation_spread, solve_eye_to_hand

__all__ = [
    "METHODS",
    "BoardDetection",
    "BoardRenderer",
    "BoardSpec",
    "CalibrationRig",
    "HandEyeResult",
    "PosePlan",
    "ToolRender",
    "Workspace",
    "board_mount",
    "detect_board",
    "is_calibration_rig",
    "parse_board",
    "parse_workspace",
    "plan_poses",
    "rotation_spread",
    "solve_eye_to_hand",
]
