"""A checkerboard in the scenario's scene, rendered by the rig in many poses (for calibration).

A copy of the scenario's scene gets a mocap body carrying a thin box whose faces show a
checkerboard texture (a PNG made here, with a white margin so that cv2.findChessboardCorners
finds it). The board is posed between the rig and the plant, tilted and shifted, and every rig
camera renders every pose (with the scenario's image noise).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import mujoco
import numpy as np
from dm_control import mjcf
from scipy.spatial.transform import Rotation

from sim.render import SceneRenderer, apply_noise, rig_from_model
from sim.scenario import Scenario
from sim.scene import build_scene
from sim.seeding import streams
from vision.calibration import Board
from vision.camera import Rig

BOARD_BODY = "calibration_board"
_PX_PER_SQUARE = 64


@dataclass(frozen=True)
class CalibrationViews:
    """Rendered views of the board: views[v][c] is camera c's BGR image of pose v."""

    views: tuple[tuple[np.ndarray, ...], ...]
    rig: Rig
    board: Board


def board_texture(board: Board) -> np.ndarray:
    """Greyscale checkerboard (one white square of margin on every side) as uint8 (H, W)."""
    nx, ny = board.cols + 1, board.rows + 1  # squares
    s = _PX_PER_SQUARE
    img = np.full(((ny + 2) * s, (nx + 2) * s), 255, np.uint8)
    for j in range(ny):
        for i in range(nx):
            if (i + j) % 2 == 0:
                img[(j + 1) * s : (j + 2) * s, (i + 1) * s : (i + 2) * s] = 30
    return img


def add_board(root: mjcf.RootElement, board: Board) -> None:
    """Add the checkerboard mocap body (texture on a 2 mm box) to an MJCF model."""
    tex = board_texture(board)
    ok, png = cv2.imencode(".png", cv2.cvtColor(tex, cv2.COLOR_GRAY2BGR))
    if not ok:  # pragma: no cover
        raise RuntimeError("cannot encode the board texture")
    root.asset.add(
        "texture", name="checkerboard", type="2d", file=mjcf.Asset(png.tobytes(), ".png")
    )
    root.asset.add(
        "material", name="checkerboard", texture="checkerboard", specular=0.0, shininess=0.0
    )
    half_x = 0.5 * (board.cols + 3) * board.square_m
    half_y = 0.5 * (board.rows + 3) * board.square_m
    body = root.worldbody.add("body", name=BOARD_BODY, mocap=True, pos=[0, 0, -5])
    body.add(
        "geom", name="calibration_board", type="box", size=[half_x, half_y, 0.001],
        material="checkerboard", contype=0, conaffinity=0, group=0,
    )  # fmt: skip


def board_poses(
    rig: Rig,
    n: int,
    rng: np.random.Generator,
    board: Board | None = None,
    distance_m: tuple[float, float] = (0.45, 0.7),
    margin_px: float = 15.0,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """`n` board poses (position [m], MuJoCo quaternion wxyz) in front of the rig.

    The board's +z faces the rig; tilts up to 35 deg about its in-plane axes, roll up to 25 deg,
    centred near the common field of view. Poses whose board (with its white margin) would not
    lie wholly inside every camera's image by `margin_px` are redrawn (up to 200 tries each),
    since findChessboardCorners needs the whole board.
    """
    board = board or Board()
    centres = np.array([c.centre for c in rig.cameras])
    c0 = centres.mean(axis=0)
    axis = np.mean([c.R[2] for c in rig.cameras], axis=0)
    axis /= np.linalg.norm(axis)
    right = np.mean([c.R[0] for c in rig.cameras], axis=0)
    down = np.cross(axis, right)
    right = np.cross(down, axis)
    hx = 0.5 * (board.cols + 3) * board.square_m
    hy = 0.5 * (board.rows + 3) * board.square_m
    outline = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]])
    poses = []
    for _ in range(n):
        for _try in range(200):
            d = rng.uniform(*distance_m)
            off = rng.uniform(-0.25, 0.25, size=2) * d * 0.4
            pos = c0 + axis * d + right * off[0] + down * off[1]
            # board frame: z towards the cameras, x along the image right
            Rb = np.stack([right, -down, -axis], axis=1)  # columns: board x, y, z in the world
            tilt = Rotation.from_euler(
                "xyz",
                [rng.uniform(-35, 35), rng.uniform(-35, 35), rng.uniform(-25, 25)],
                degrees=True,
            )
            R = Rb @ tilt.as_matrix()
            corners = pos + outline @ R.T
            if all(bool(np.all(c.in_image(c.project(corners), margin_px))) for c in rig.cameras):
                break
        q = Rotation.from_matrix(R).as_quat()  # xyzw
        poses.append((pos, np.array([q[3], q[0], q[1], q[2]])))
    return poses


PLANT_GEOM_PREFIXES = ("bloom", "leaf", "stem")
_HIDDEN_GROUP = 5  # not drawn by a default mjvOption (groups 0-2 are)


def render_board_views(
    scenario: Scenario,
    seed: int,
    n_poses: int = 20,
    board: Board | None = None,
    hide_plant: bool = True,
) -> CalibrationViews:
    """Render every rig camera for `n_poses` board poses in the scenario's scene.

    Args:
        scenario: The scenario (its rig, image size, lights and noise are used).
        seed: Scene seed (the plant behind the board; the board poses use the same seed).
        n_poses: Number of board poses (>= 15 recommended).
        board: The checkerboard (default 9x6 inner corners, 25 mm squares).
        hide_plant: Calibrate as in a workshop, with the plant out of the picture (its leaves
            reach to within 0.5 m of the rig and would cover the board).
    """
    board = board or Board()
    scene = build_scene(scenario, seed)
    add_board(scene.root, board)
    model = scene.compile()
    if hide_plant:
        for g in range(model.ngeom):
            if model.geom(g).name.startswith(PLANT_GEOM_PREFIXES):
                model.geom_group[g] = _HIDDEN_GROUP
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, BOARD_BODY)
    mocap = int(model.body_mocapid[bid])
    cams = scenario.cameras
    rig = rig_from_model(model, data, scene.rig_cameras, cams.width, cams.height)
    rng = np.random.default_rng(seed + 7919)
    noise_rng = streams(seed)["noise"]
    views = []
    with SceneRenderer(model, cams.width, cams.height, shadows=False) as renderer:
        for pos, quat in board_poses(rig, n_poses, rng, board):
            data.mocap_pos[mocap] = pos
            data.mocap_quat[mocap] = quat
            mujoco.mj_forward(model, data)
            imgs = []
            for name in scene.rig_cameras:
                rgb = apply_noise(renderer.rgb(data, name), scenario.noise, noise_rng)
                imgs.append(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            views.append(tuple(imgs))
    return CalibrationViews(tuple(views), rig, board)
