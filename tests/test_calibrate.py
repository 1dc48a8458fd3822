"""avg calibrate: ChArUco board rendering and detection, pose planning, the eye-to-hand solve,
and the pipeline step / CLI against a fake rig (a camera with a known pose, an arm that goes
exactly where told inside a box)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from avgcli.calibrate import (
    METHODS,
    BoardRenderer,
    BoardSpec,
    CalibrationRig,
    Workspace,
    board_mount,
    detect_board,
    is_calibration_rig,
    parse_board,
    parse_workspace,
    plan_poses,
    rotation_spread,
    solve_eye_to_hand,
)
from avgcli.calibrate.detect import BoardDetection
from avgcli.calibrate.geometry import from_rt, from_rvec, invert, rotation_about, rotation_angle_deg
from avgcli.camera import camera_to_robot_matrix, intrinsics
from avgcli.cli.main import app
from avgcli.drivers import registry
from avgcli.drivers.base import ActionSpec, Clip, Driver, DriverError, Frame, Target
from avgcli.errors import UsageError
from avgcli.manifest.io import Dataset
from avgcli.manifest.paper import default_camera
from avgcli.pipeline.calibrate import (
    CalibrateConfig,
    CalibrationAborted,
    CalibrationRejected,
    run_calibrate,
)

from .helpers import cli_json

runner = CliRunner()
SPEC = BoardSpec()
CAM = default_camera()  # the paper's camera: 256 x 256 px, 1 m above the table, looking down
K = intrinsics(CAM)
NOMINAL = camera_to_robot_matrix(CAM)
#: The twin's true camera: 2-3 cm and ~2.5 degrees away from the manifest's nominal one.
TRUTH = NOMINAL @ from_rt(rotation_about([1.0, 0.5, 0.2], math.radians(2.5)), [0.02, -0.015, 0.03])


class FakeRig(Driver):
    """A rig that implements :class:`CalibrationRig`: the TCP goes exactly where told inside
    a box (else ``DriverError`` before moving), the camera sees a plain grey table and
    whatever the attached tool renderer draws.

    ``fault_at``: the move (0-based) that faults half way (the arm moved, then stopped).
    ``interrupt_at``: the move that raises ``KeyboardInterrupt`` (Ctrl-C).
    ``twin``: whether ``twin_camera_to_robot`` reports the truth (else a "real" rig).
    """

    name = "fakerig"

    def __init__(self, options: dict[str, Any] | None = None, **kw: Any) -> None:
        super().__init__(options)
        opts = {**(options or {}), **kw}
        self.truth = np.asarray(opts.get("truth", TRUTH))
        self.low = np.asarray(opts.get("low", (-0.85, -0.85, 0.02)))
        self.high = np.asarray(opts.get("high", (0.85, 0.85, 1.0)))
        self.fault_at = opts.get("fault_at")
        self.interrupt_at = opts.get("interrupt_at")
        self.twin = bool(opts.get("twin", True))
        self.pose = from_rt(rotation_about([1, 0, 0], math.pi), [0.3, 0.0, 0.5])  # tool down
        self.moves: list[np.ndarray] = []
        self.render: Any = None

    # -- CalibrationRig ----------------------------------------------------------------
    def tcp_pose(self) -> np.ndarray:
        return self.pose.copy()

    def move_tcp(self, pose: np.ndarray) -> None:
        p = np.asarray(pose)[:3, 3]
        for axis, v, lo, hi in zip("xyz", p, self.low, self.high, strict=True):
            if not lo <= v <= hi:
                raise DriverError(f"workspace limit: TCP {axis}={v:.3f} m outside [{lo}, {hi}]")
        index = len(self.moves)
        self.moves.append(np.asarray(pose).copy())
        if index == self.interrupt_at:
            raise KeyboardInterrupt
        if index == self.fault_at:
            self.pose = from_rt(self.pose[:3, :3], (self.pose[:3, 3] + p) / 2)
            raise DriverError("protective stop")
        self.pose = np.asarray(pose, dtype=np.float64).copy()

    def capture(self) -> Frame:
        rgb = np.full((CAM.height, CAM.width, 3), (150, 140, 125), np.uint8)
        depth = np.full((CAM.height, CAM.width), 1.0, np.float32)
        if self.render is not None:
            self.render(rgb, depth, self.pose, self.truth, K)
        return Frame(rgb=rgb, depth=depth, timestamp=0.0)

    def camera_intrinsics(self) -> tuple[float, float, float, float, int, int]:
        return CAM.fx, CAM.fy, CAM.cx, CAM.cy, CAM.width, CAM.height

    def attach_tool(self, render: Any) -> None:  # None detaches
        self.render = render

    @property
    def twin_camera_to_robot(self) -> np.ndarray | None:
        return self.truth.copy() if self.twin else None

    # -- the rest of the driver interface: not used by calibration ------------------------
    def pick(self, target: Target) -> None:
        raise DriverError("fake rig cannot pick")

    def perform(self, action: ActionSpec) -> Clip:
        raise DriverError("fake rig cannot perform")

    def place(self, target: Target) -> None:
        raise DriverError("fake rig cannot place")

    def put_back(self) -> None:
        raise DriverError("fake rig cannot put back")

    def home(self) -> None:
        pass


def _errors(t: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(t[:3, 3] - truth[:3, 3]) * 1000), rotation_angle_deg(t, truth)


def _manifest_bytes(ds: Dataset) -> bytes:
    return (ds.root / "manifest.json").read_bytes()


# -- board, render, detect --------------------------------------------------------------
def test_board_spec_parsing_and_refusals() -> None:
    b = parse_board("5x7")
    assert (b.cols, b.rows, b.n_corners) == (5, 7, 24)
    assert b.corners_m().shape == (24, 3)
    assert b.image(20).shape == (7 * 20 + 20, 5 * 20 + 20)
    with pytest.raises(UsageError, match="COLSxROWS"):
        parse_board("5by7")
    with pytest.raises(UsageError, match="below the square size"):
        parse_board("5x7", square_m=0.03, marker_m=0.03)
    with pytest.raises(UsageError, match="needs 60 markers"):
        parse_board("11x11", dictionary="4X4_50")


def test_render_then_detect_recovers_the_board_pose() -> None:
    mount = board_mount(SPEC)
    renderer = BoardRenderer(SPEC, mount, noise_std=2.0, blur_sigma=0.5)
    centre = from_rt(np.eye(3), [-SPEC.size_m[0] / 2, -SPEC.size_m[1] / 2, 0])
    for tilt in ((0.3, 0.0), (-0.2, 0.35)):
        r = rotation_about([1, 0, 0], tilt[0]) @ rotation_about([0, 1, 0], tilt[1])
        t_cam_board = from_rt(r, [0.02, -0.01, 0.7]) @ centre
        t_base_tcp = TRUTH @ t_cam_board @ invert(mount)
        rgb = np.full((CAM.height, CAM.width, 3), 140, np.uint8)
        depth = np.zeros((CAM.height, CAM.width), np.float32)
        renderer(rgb, depth, t_base_tcp, TRUTH, K)
        det = detect_board(rgb, SPEC, K)
        assert det is not None and len(det.ids) == SPEC.n_corners
        e_t, e_r = _errors(det.T_cam_board, t_cam_board)
        assert e_t < 2.0 and e_r < 0.5, (e_t, e_r)
        assert det.reprojection_px < 0.3
        # the board's depth is drawn too: the plane about 0.7 m away along the axis
        assert 0.6 < float(np.median(depth[depth > 0])) < 0.8


def test_renderer_takes_k_as_a_matrix_or_a_tuple() -> None:
    mount = board_mount(SPEC)
    pose = TRUTH @ from_rt(np.eye(3), [-0.1, -0.14, 0.7]) @ invert(mount)
    images = []
    for k in (K, (CAM.fx, CAM.fy, CAM.cx, CAM.cy), (CAM.fx, CAM.fy, CAM.cx, CAM.cy, 256, 256)):
        rgb = np.full((CAM.height, CAM.width, 3), 140, np.uint8)
        BoardRenderer(SPEC, mount)(rgb, np.zeros(rgb.shape[:2], np.float32), pose, TRUTH, k)
        images.append(rgb)
    assert (images[0] != 140).any()
    assert all(np.array_equal(images[0], im) for im in images[1:])


def test_board_facing_away_is_not_drawn() -> None:
    mount = board_mount(SPEC)
    renderer = BoardRenderer(SPEC, mount)
    flip = from_rt(rotation_about([1, 0, 0], math.pi), [0, 0, 0.7])  # printed side away
    rgb = np.full((CAM.height, CAM.width, 3), 140, np.uint8)
    renderer(rgb, np.zeros(rgb.shape[:2], np.float32), TRUTH @ flip @ invert(mount), TRUTH, K)
    assert (rgb == 140).all() and detect_board(rgb, SPEC, K) is None


# -- planning ---------------------------------------------------------------------------
def test_plan_varies_rotation_about_two_axes_in_view_and_workspace() -> None:
    mount = board_mount(SPEC)
    ws = Workspace()
    plan = plan_poses(15, SPEC, mount, NOMINAL, K, CAM.width, CAM.height, ws)
    assert len(plan.poses) == 15
    assert all(ws.violation(p[:3, 3]) is None for p in plan.poses)
    s1, s2 = rotation_spread(plan.poses)
    assert math.degrees(s2) > 10 and s2 / s1 > 0.3  # about two axes, not one
    for p in plan.poses:  # the board would be in the nominal camera's image
        c = invert(NOMINAL) @ p @ mount @ np.array([SPEC.size_m[0] / 2, SPEC.size_m[1] / 2, 0, 1])
        u, v = (K @ c[:3])[:2] / c[2]
        assert 0 < u < CAM.width and 0 < v < CAM.height


def test_plan_refuses_poses_outside_the_workspace() -> None:
    # A box whose ceiling cuts through the planned heights: the higher poses are refused.
    ws = parse_workspace("0.2,0.9,-0.5,0.5,0.05,0.30")
    plan = plan_poses(10, SPEC, board_mount(SPEC), NOMINAL, K, CAM.width, CAM.height, ws)
    assert plan.refused and all("z=" in why and "above" in why for _, why in plan.refused)
    assert all(p[2, 3] <= 0.30 for p in plan.poses)
    with pytest.raises(UsageError, match="XMIN,XMAX"):
        parse_workspace("1,2,3")
    with pytest.raises(UsageError, match="below its high"):
        parse_workspace("0.9,0.2,-0.5,0.5,0.05,0.8")
    with pytest.raises(UsageError, match="at least 3 poses"):
        plan_poses(2, SPEC, board_mount(SPEC), NOMINAL, K, CAM.width, CAM.height)


# -- the solve --------------------------------------------------------------------------
def _synthetic(n: int, noise_px: float, seed: int = 0) -> tuple[list, list, np.ndarray]:
    """TCP poses and board detections from exact projection plus pixel noise (no images)."""
    rng = np.random.default_rng(seed)
    mount = board_mount(SPEC) @ from_rt(rotation_about([0, 1, 1], 0.03), [0.004, -0.003, 0.006])
    plan = plan_poses(n, SPEC, board_mount(SPEC), NOMINAL, K, CAM.width, CAM.height)
    obj = SPEC.corners_m()
    tcp, dets = [], []
    for pose in plan.poses:
        t_cam_board = invert(TRUTH) @ pose @ mount
        r, _ = cv2.Rodrigues(t_cam_board[:3, :3])
        img, _ = cv2.projectPoints(obj, r, t_cam_board[:3, 3], K, None)
        img = img.reshape(-1, 2) + rng.normal(0, noise_px, (len(obj), 2))
        ok, rv, tv = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_IPPE)
        assert ok
        dets.append(BoardDetection(np.arange(len(obj)), img, obj, from_rvec(rv, tv), 0.0))
        tcp.append(pose)
    return tcp, dets, mount


@pytest.mark.parametrize("method", METHODS)
def test_solve_recovers_a_known_transform(method: str) -> None:
    tcp, dets, mount = _synthetic(15, noise_px=0.15)
    res = solve_eye_to_hand(tcp, dets, K, method)
    e_t, e_r = _errors(res.T_base_cam, TRUTH)
    assert e_t <= 2.0 and e_r <= 0.2, (method, e_t, e_r)
    assert np.linalg.norm(res.T_tcp_board[:3, 3] - mount[:3, 3]) < 0.003
    assert 0.1 < res.reprojection_px < 0.3  # about the injected noise (0.15 px per axis)
    assert res.method == f"{method}+lm" and res.poses == 15


def test_solve_without_refinement_and_bad_input() -> None:
    tcp, dets, _ = _synthetic(15, noise_px=0.1)
    res = solve_eye_to_hand(tcp, dets, K, "park", refine=False)
    e_t, e_r = _errors(res.T_base_cam, TRUTH)
    assert e_t < 5.0 and e_r < 0.5 and res.method == "park"
    with pytest.raises(ValueError, match="at least 3"):
        solve_eye_to_hand(tcp[:2], dets[:2], K)
    with pytest.raises(ValueError, match="unknown method"):
        solve_eye_to_hand(tcp, dets, K, "magic")


def test_rotation_about_one_axis_is_degenerate() -> None:
    poses = [from_rt(rotation_about([0, 0, 1], 0.2 * i), [0.5, 0, 0.4]) for i in range(6)]
    s1, s2 = rotation_spread(poses)
    assert s1 > 0.1 and s2 < 1e-9


# -- the pipeline step with a fake rig -------------------------------------------------
def test_fake_rig_is_a_calibration_rig() -> None:
    assert isinstance(FakeRig(), CalibrationRig)
    assert not isinstance(registry.make_driver("sim", {}), CalibrationRig)
    assert not is_calibration_rig(registry.make_driver("sim", {}))

    class NotYetConnected(FakeRig):
        @property
        def twin_camera_to_robot(self) -> np.ndarray | None:
            raise AttributeError("no twin before connect()")

    assert is_calibration_rig(NotYetConnected())


def test_calibrate_on_a_twin_meets_the_bounds_and_writes_the_camera(paper_ds: Dataset) -> None:
    rig = FakeRig()
    seen: list[tuple[int, int]] = []
    res = run_calibrate(
        CalibrateConfig(dataset=paper_ds.root, rig=rig, poses=12),
        progress=lambda done, total, desc: seen.append((done, total)),
    )
    out = res.to_json()
    assert out["translation_error_mm"] <= 2.0 and out["rotation_error_deg"] <= 0.2, out
    assert out["reprojection_px"] < 0.5 and out["poses"] == 12
    assert seen[-1] == (12, 12)
    assert np.allclose(rig.pose, FakeRig().pose)  # back where it started
    cam = Dataset.open(paper_ds.root).manifest.camera
    assert cam is not None and cam.calibration is not None
    assert cam.calibration.poses == 12 and cam.calibration.method == "park+lm"
    assert cam.calibration.reprojection_px == pytest.approx(out["reprojection_px"], abs=1e-3)
    e_t, e_r = _errors(np.asarray(cam.camera_to_robot), TRUTH)
    assert e_t <= 2.0 and e_r <= 0.2
    assert (cam.fx, cam.width) == (CAM.fx, CAM.width)


def test_intrinsics_may_come_as_a_mapping(paper_ds: Dataset) -> None:
    rig = FakeRig()
    fx, fy, cx, cy, w, h = rig.camera_intrinsics()
    rig.camera_intrinsics = lambda: {  # type: ignore[method-assign]
        "width": w,
        "height": h,
        "fx": fx,
        "fy": fy,
        "cx": cx,
        "cy": cy,
    }
    res = run_calibrate(CalibrateConfig(dataset=paper_ds.root, rig=rig, poses=8))
    assert res.poses == 8 and res.translation_error_mm is not None
    rig.camera_intrinsics = lambda: {"fx": fx}  # type: ignore[method-assign]
    with pytest.raises(UsageError, match="not fx, fy, cx, cy, width, height"):
        run_calibrate(CalibrateConfig(dataset=paper_ds.root, rig=rig))


def test_driver_refusing_poses_outside_its_limits_skips_them(paper_ds: Dataset) -> None:
    # The arm's box is lower than the planner's: it refuses the highest poses before moving.
    plan = plan_poses(15, SPEC, board_mount(SPEC), NOMINAL, K, CAM.width, CAM.height)
    heights = sorted(p[2, 3] for p in plan.poses)
    rig = FakeRig(high=(0.85, 0.85, float(heights[-2]) - 1e-4))  # refuses the top two
    res = run_calibrate(CalibrateConfig(dataset=paper_ds.root, rig=rig, poses=15))
    refused = [why for _, why in res.skipped if "refused" in why]
    assert len(refused) == 2 and all("workspace limit" in why for why in refused)
    assert res.poses == 13 and res.translation_error_mm is not None
    assert res.translation_error_mm <= 2.0
    # its start pose (z = 0.5 m) is outside its own box too: it stays at the last pose
    assert res.warnings and "did not return to the start pose" in res.warnings[0]


def test_driver_refusing_every_pose_stops_without_writing(paper_ds: Dataset) -> None:
    before = _manifest_bytes(paper_ds)
    rig = FakeRig(high=(0.85, 0.85, 0.1))  # nothing planned is reachable
    with pytest.raises(CalibrationAborted, match="refused 3 poses in a row"):
        run_calibrate(CalibrateConfig(dataset=paper_ds.root, rig=rig))
    assert _manifest_bytes(paper_ds) == before and not rig.moves


def test_a_too_large_error_is_refused_and_nothing_written(paper_ds: Dataset) -> None:
    before = _manifest_bytes(paper_ds)
    # The printed board is 10 % larger than the operator said: every PnP pose is scaled
    # wrongly, and no camera pose explains all views; the chain error gives it away.
    rig = FakeRig()
    cfg = CalibrateConfig(dataset=paper_ds.root, rig=rig, square_m=0.044, marker_m=0.033)
    with pytest.raises(CalibrationRejected, match="exceeds --max-error 1 px; manifest untouched"):
        # the twin draws what the config says, so give it the true board explicitly
        rig.attach_tool = lambda render: FakeRig.attach_tool(  # type: ignore[method-assign]
            rig, BoardRenderer(SPEC, board_mount(SPEC), noise_std=2.0, blur_sigma=0.5)
        )
        run_calibrate(cfg)
    assert _manifest_bytes(paper_ds) == before
    tight = CalibrateConfig(dataset=paper_ds.root, rig=FakeRig(), max_reprojection_px=0.01)
    with pytest.raises(CalibrationRejected, match=r"exceeds --max-error 0\.01 px"):
        run_calibrate(tight)
    assert _manifest_bytes(paper_ds) == before


def test_a_fault_or_ctrl_c_mid_run_writes_nothing(paper_ds: Dataset) -> None:
    before = _manifest_bytes(paper_ds)
    rig = FakeRig(fault_at=4)
    with pytest.raises(
        CalibrationAborted, match="pose 5/15: protective stop; calibration stopped, nothing written"
    ):
        run_calibrate(CalibrateConfig(dataset=paper_ds.root, rig=rig))
    assert len(rig.moves) == 5  # nothing commanded after the fault
    rig = FakeRig(interrupt_at=2)
    with pytest.raises(KeyboardInterrupt):
        run_calibrate(CalibrateConfig(dataset=paper_ds.root, rig=rig))
    assert len(rig.moves) == 3 and _manifest_bytes(paper_ds) == before


def test_a_real_rig_asks_the_operator_and_reports_no_truth(paper_ds: Dataset) -> None:
    before = _manifest_bytes(paper_ds)
    rig = FakeRig(twin=False)
    asked: list[str] = []
    with pytest.raises(UsageError, match="did not confirm"):
        run_calibrate(
            CalibrateConfig(
                dataset=paper_ds.root, rig=rig, confirm=lambda m: asked.append(m) or False
            )
        )
    assert not rig.moves and _manifest_bytes(paper_ds) == before
    assert "Mount the 5x7 charuco 40/30 mm 4X4_50 board" in asked[0]
    with pytest.raises(UsageError, match="run it in a terminal"):
        run_calibrate(CalibrateConfig(dataset=paper_ds.root, rig=rig))
    # The operator mounted it (our fake draws the board as a real camera would see it).
    rig.render = BoardRenderer(SPEC, board_mount(SPEC), noise_std=2.0, blur_sigma=0.5)
    out = run_calibrate(
        CalibrateConfig(dataset=paper_ds.root, rig=rig, confirm=lambda m: True, settle_s=0.0)
    ).to_json()
    assert "translation_error_mm" not in out and "rotation_error_deg" not in out
    assert out["poses"] == 15 and out["reprojection_px"] < 0.5


def test_a_driver_that_cannot_calibrate_is_a_usage_error(paper_ds: Dataset) -> None:
    with pytest.raises(UsageError, match="driver 'sim' cannot calibrate; use --driver ur"):
        run_calibrate(CalibrateConfig(dataset=paper_ds.root, driver="sim"))


# -- the CLI ------------------------------------------------------------------------------
@pytest.fixture
def fake_registered(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(registry.BUILTIN, "fakerig", "tests.test_calibrate:FakeRig")


def test_cli_json_keys_on_a_twin(paper_ds: Dataset, fake_registered: None) -> None:
    args = ["calibrate", "-d", str(paper_ds.root), "--driver", "fakerig", "--poses", "10"]
    r = runner.invoke(app, [*args, "--json"])
    assert r.exit_code == 0, r.output
    out = cli_json(r.stdout)
    assert {"translation_error_mm", "rotation_error_deg", "reprojection_px", "poses"} <= set(out)
    assert out["poses"] == 10 and out["translation_error_mm"] <= 2.0
    assert out["rotation_error_deg"] <= 0.2
    assert "NaN" not in r.stdout
    cam = Dataset.open(paper_ds.root).manifest.camera
    assert cam is not None and cam.calibration is not None and cam.calibration.driver == "fakerig"


def test_cli_saves_a_printable_board(tmp_path: Path) -> None:
    path = tmp_path / "board.png"
    r = runner.invoke(app, ["calibrate", "--save-board", str(path), "--dpi", "150", "--json"])
    assert r.exit_code == 0, r.output
    assert cli_json(r.stdout)["board"] == "5x7 charuco 40/30 mm 4X4_50"
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    per_square = round(0.04 / 0.0254 * 150)  # 236 px: 40 mm at 150 dpi
    assert img.shape == (7 * per_square + per_square, 5 * per_square + per_square)
    assert detect_board(np.ascontiguousarray(img[::4, ::4]), SPEC, K) is not None
    r = runner.invoke(app, ["calibrate", "--save-board", str(tmp_path / "board.jpg")])
    assert r.exit_code == 2 and ".png" in r.output


def test_cli_dry_run_and_errors(paper_ds: Dataset, fake_registered: None) -> None:
    before = _manifest_bytes(paper_ds)
    base = ["calibrate", "-d", str(paper_ds.root), "--driver", "fakerig"]
    r = runner.invoke(app, [*base, "--dry-run", "--json"])
    assert r.exit_code == 0, r.output
    out = cli_json(r.stdout)
    assert out["dry_run"] is True and out["poses"] == 15 and len(out["tcp_poses"]) == 15
    r = runner.invoke(app, [*base, "--max-error", "0.01"])
    assert r.exit_code == 1 and "manifest untouched" in r.output
    assert len(r.output.strip().splitlines()) == 1
    r = runner.invoke(app, [*base, "--method", "tsay"])
    assert r.exit_code == 2 and "did you mean 'tsai'" in r.output
    r = runner.invoke(app, ["calibrate", "-d", str(paper_ds.root), "--driver", "sim"])
    assert r.exit_code == 2 and "cannot calibrate" in r.output
    assert _manifest_bytes(paper_ds) == before


# -- the ur twin, end to end --------------
@pytest.mark.slow
def test_calibrate_the_ur_twin_end_to_end(paper_ds: Dataset) -> None:
    pytest.importorskip(
        "avgcli.drivers.ur", reason="the ur driver is not installed"
    )
    args = ["calibrate", "-d", str(paper_ds.root), "--driver", "ur"]
    r = runner.invoke(app, [*args, "--driver-opt", "backend=twin", "--json"])
    assert r.exit_code == 0, r.output
    out = cli_json(r.stdout)
    assert out["translation_error_mm"] <= 2.0 and out["rotation_error_deg"] <= 0.2, out
    assert out["poses"] >= 6
