"""One harvest episode: perceive, plan, cut, hold, drop, score.

Description: build the scene of a scenario and seed, let it settle, render the rig's cameras
with the scenario's image noise, localise the blooms from the images and rig alone, plan each
harvest with the robot package and execute it in MuJoCo at the physics rate, the servos
tracking the trajectories. Re-perceive after each harvest. Scripted events (light, camera
knocked out of calibration) happen at their times.
Randomizations: those of the scene (see sim.scenario.Scenario), the sensor noise per image.
Success conditions: a unit is harvested when its stem was cut by the jaws (sim.cutting) and it
lies in the bin at the end. Ground truth scores; it never acts.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import mujoco
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation

from robot import (
    Arm,
    HarvestConfig,
    HarvestPlan,
    JointTrajectory,
    PlanningError,
    RobotError,
    Segment,
    order_targets,
    plan_carry,
    plan_harvest,
    plan_regrip,
    plan_trajectory,
    solve_ik,
)
from robot.arm import servo_ctrl
from sim.cutting import ContactLog, Cutter
from sim.errors import HarvestError
from sim.render import SceneRenderer, apply_noise, rig_from_model
from sim.results import BloomResult, EpisodeResult, summarise
from sim.scenario import CameraShiftEvent, LightEvent, Scenario
from sim.scene import ARM_PREFIX, BIN_PREFIX, OVERVIEW_CAMERA, Scene, build_scene
from sim.seeding import streams
from sim.snapshot import settle
from sim.strategy import Strategy, strategy
from sim.targets import HarvestTarget, deeper, harvest_targets
from sim.truth import BloomTruth, scene_truth
from vision.camera import Rig
from vision.pipeline import Localization, run_pipeline
from vision.segment import Segmentation

ARM_ACTUATORS = tuple(
    f"{ARM_PREFIX}{n}" for n in ("base_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch")
)
CLIPPER_ACTUATOR = f"{ARM_PREFIX}clipper"
# The cut point opens this high above the bin's floor centre: blooms hang below the jaws [m].
DROP_HEIGHT_M = 0.42
# A target within this of an already attempted one is the same unit seen again [m].
SAME_UNIT_M = 0.04
# Time given at the end for dropped blooms to come to rest [s].
FINAL_SETTLE_S = 0.6
# The clipper's encoder (mean half-gap of the jaws), after a close: it reads below EMPTY_GAP_M
# when the jaws shut on nothing (a bloom stem, radius 1.8..3.2 mm, reads 0.7..2.5 mm) and above
# WIDE_GAP_M when something thicker than a bloom stem, or two stems, stopped them [m].
EMPTY_GAP_M = 0.0003
WIDE_GAP_M = 0.003
# Shut on nothing with the jaw pair's centre farther than this off the centre line: one jaw was
# held by the stem at that side [m].
SHIFT_M = 0.006
# Stopped wide: back off this far, come in with the jaws between these half-gaps [m].
REGRIP_BACK_M = 0.05
MIN_OPENING_M = 0.006
MAX_OPENING_M = 0.015
# The clipper's geometry (arm.xml: pad faces 1 mm inside each jaw's slide origin) and the
# crop's nominal stem radius, the controller's prior knowledge [m].
PAD_FACE_M = 0.001
STEM_RADIUS_M = 0.0025
VIDEO_FPS = 20
VIDEO_SIZE = (480, 360)


@dataclass
class _Attempt:
    target: HarvestTarget
    start_s: float
    end_s: float | None = None
    cut: list[int] = field(default_factory=list)
    regrips: int = 0
    failure: str | None = None  # unreachable / error, decided while acting


@dataclass
class _World:
    """The running simulation: model, state and what acts on it."""

    scene: Scene
    model: mujoco.MjModel
    data: mujoco.MjData
    arm: Arm
    cutter: Cutter
    log: ContactLog
    rig: Rig  # the calibration, as measured before the episode
    renderer: SceneRenderer
    noise_rng: np.random.Generator
    T_world_arm: tuple[np.ndarray, np.ndarray]  # rotation, translation of the arm base
    arm_qpos: np.ndarray
    act: np.ndarray
    clipper_act: int
    clipper_sensors: tuple[int, int, int]  # sensordata of the encoders: gap, left, right jaw
    events: list[CameraShiftEvent | LightEvent]
    key_light: int
    base_light: np.ndarray
    video: list[np.ndarray] | None
    video_renderer: SceneRenderer | None
    strategy: Strategy  # what the harvester does (the scenario's harvester section)
    next_frame_s: float = 0.0
    steps: int = 0
    truth0: list[BloomTruth] = field(default_factory=list)  # for scoring only
    park: np.ndarray = field(default_factory=lambda: np.zeros(4))
    # The unit the current attempt is meant for, to tell damage from work (scoring only).
    target: int | None = None
    wall: dict[str, float] = field(
        default_factory=lambda: {"physics": 0.0, "rendering": 0.0, "vision": 0.0, "planning": 0.0}
    )

    def to_arm(self, p_world: np.ndarray) -> np.ndarray:
        R, t = self.T_world_arm
        return R.T @ (np.asarray(p_world, dtype=float) - t)

    def q(self) -> np.ndarray:
        return self.data.qpos[self.arm_qpos].copy()


def _apply_events(w: _World) -> None:
    """Apply scripted events whose time has come (physical changes; rig.json stays as it was)."""
    while w.events and w.events[0].time_s <= w.data.time + 1e-9:
        ev = w.events.pop(0)
        if isinstance(ev, LightEvent):
            w.model.light_diffuse[w.key_light] = (
                w.base_light * ev.intensity / max(float(w.base_light.max()), 1e-9)
            )
        else:
            cam = w.model.camera(w.scene.rig_cameras[ev.camera]).id
            w.model.cam_pos[cam] += np.array(ev.translation_mm) * 1e-3
            rot = Rotation.from_euler("xyz", ev.rotation_deg, degrees=True)
            x, y, z, s = (Rotation.from_quat(np.roll(w.model.cam_quat[cam], -1)) * rot).as_quat()
            w.model.cam_quat[cam] = (s, x, y, z)


def _grab_frame(w: _World) -> None:
    if w.video is None or w.video_renderer is None or w.data.time + 1e-9 < w.next_frame_s:
        return
    t0 = time.perf_counter()
    w.video.append(w.video_renderer.rgb(w.data, OVERVIEW_CAMERA))
    w.next_frame_s += 1.0 / VIDEO_FPS
    w.wall["rendering"] += time.perf_counter() - t0


def _check_state(w: _World) -> None:
    if not np.all(np.isfinite(w.data.qpos)) or not np.all(np.isfinite(w.data.qvel)):
        raise HarvestError(f"non-finite state at t = {w.data.time:.3f} s")
    bad = [mujoco.mjtWarning(i).name for i, n in enumerate(w.data.warning.number) if n]
    if bad:
        raise HarvestError(f"MuJoCo warning {', '.join(bad)} at t = {w.data.time:.3f} s")


# Contacts are read (cut rule, damage) every this many physics steps: 100 Hz, while the
# clipper takes ~0.3 s to close.
CONTACT_EVERY = 5


def _step(w: _World, cuts: list[int]) -> None:
    t0 = time.perf_counter()
    mujoco.mj_step(w.model, w.data)
    w.steps += 1
    if w.steps % CONTACT_EVERY == 0:
        cuts.extend(w.cutter.step(w.data, w.target, w.log))
    w.wall["physics"] += time.perf_counter() - t0
    _apply_events(w)
    _grab_frame(w)


def _perceive(w: _World, crop: str, scenario: Scenario) -> tuple[Localization, list[np.ndarray]]:
    """Render the rig's cameras (with noise) and run the vision pipeline on them."""
    t0 = time.perf_counter()
    images: list[np.ndarray] = [
        cv2.cvtColor(
            apply_noise(w.renderer.rgb(w.data, cam), scenario.noise, w.noise_rng),
            cv2.COLOR_RGB2BGR,
        )
        for cam in w.scene.rig_cameras
    ]
    t1 = time.perf_counter()
    loc = run_pipeline(images, w.rig, crop, w.strategy.method, w.strategy.vision)
    w.wall["rendering"] += t1 - t0
    w.wall["vision"] += time.perf_counter() - t1
    return loc, images


def _follow(
    w: _World, tr: JointTrajectory, clipper: np.ndarray | None, time_limit_s: float, cuts: list[int]
) -> bool:
    """Track a 4-joint reference (and clipper commands) at the physics rate; False at the limit."""
    t0 = time.perf_counter()
    ctrl = servo_ctrl(w.arm, tr.q[:, :4], tr.qd[:, :4], tr.qdd[:, :4])
    w.wall["planning"] += time.perf_counter() - t0
    for k in range(1, len(tr.t)):  # sample 0 repeats the previous segment's last sample
        if w.data.time >= time_limit_s:
            return False
        w.data.ctrl[w.act] = ctrl[k]
        if clipper is not None:
            w.data.ctrl[w.clipper_act] = clipper[k]
        _step(w, cuts)
    _check_state(w)
    return True


def _encoders(w: _World) -> tuple[float, float, float]:
    """The clipper's encoders: mean half-gap, left and right jaw slide [m]."""
    gap, left, right = (float(w.data.sensordata[a]) for a in w.clipper_sensors)
    return gap, left, right


def _regrip_for(
    gap_m: float, left_m: float, right_m: float, probe_m: float
) -> dict[str, float] | None:
    """What to try after a close, from the clipper's encoders [m]; None: the close looks right.

    Args:
        gap_m: Mean half-gap of the jaws.
        left_m, right_m: Each jaw's slide (where its pad stopped).
        probe_m: How much deeper to close again when the jaws shut on nothing (`Strategy.probes_m`).

    Jaws shut on nothing: the stem stands deeper (or, for a hanging twig, nearer) than
    estimated, reach there by `probe_m`; if one jaw was
    held back while the other swung across (the floating pair ended far off the centre line),
    the stem that held it stands on that side: come in again centred there. Jaws stopped wider
    than any bloom stem: a second stem is between them; the one nearer the clipper's centre
    line is taken for the unit's (the aim is better than the neighbours' spacing), and the jaws
    come in again centred on it, opened only halfway to the other.
    """
    if gap_m < EMPTY_GAP_M:
        shift = 0.5 * (left_m - right_m)  # the pair's centre, clipper y (+ towards the left)
        if abs(shift) <= SHIFT_M:
            return {"advance_m": probe_m}
        return {"advance_m": probe_m, "back_m": REGRIP_BACK_M, "lateral_m": shift}
    if gap_m <= WIDE_GAP_M:
        return None
    # Pad faces (clipper y, + towards the left jaw) and the centres of what they touch.
    on_left = left_m + PAD_FACE_M - STEM_RADIUS_M
    on_right = -(right_m + PAD_FACE_M) + STEM_RADIUS_M
    centre, other = sorted((on_left, on_right), key=abs)
    opening = float(np.clip(0.5 * abs(other - centre), MIN_OPENING_M, MAX_OPENING_M))
    return {"back_m": REGRIP_BACK_M, "lateral_m": centre, "opening_m": opening}


def _execute(
    w: _World,
    plan: HarvestPlan,
    drop: np.ndarray,
    cfg: HarvestConfig,
    time_limit_s: float,
) -> tuple[list[int], bool, int]:
    """Run a plan in MuJoCo, regripping while the clipper's encoder says the close went wrong.

    Returns the stems cut, whether it ran to the end, and the number of regrips. Jaws still
    shut on nothing after the regrips retreat and skip the bin (the episode parks next).
    """
    cuts: list[int] = []

    def run(segments: tuple[Segment, ...]) -> bool:
        return all(
            _follow(w, s.trajectory, s.trajectory.q[:, 4], time_limit_s, cuts) for s in segments
        )

    if not run(plan.segments[:3]):  # to_precut, approach, close
        return cuts, False, 0
    carry = plan.segments[3:]
    q_closed, regrips, shut = plan.q_cut, 0, 0
    probes = w.strategy.probes_m
    while regrips < w.strategy.max_regrips:
        how = _regrip_for(*_encoders(w), probe_m=probes[min(shut, len(probes) - 1)])
        if how is None:
            break
        shut += "advance_m" in how
        try:
            regrip = plan_regrip(w.arm, q_closed, plan.pitch, cfg, **how)
            q_next = regrip[-1].trajectory.q[-1, :4]
            after = plan_carry(w.arm, q_next, plan.pitch, drop, cfg)
        except (PlanningError, RobotError):
            break
        if not run(regrip):
            return cuts, False, regrips + 1
        q_closed, carry, regrips = q_next, after, regrips + 1
    if _encoders(w)[0] < EMPTY_GAP_M:
        carry = carry[:1]  # nothing held: retract only
    return cuts, run(carry), regrips


def _park(w: _World, time_limit_s: float) -> bool:
    """Move to the park pose (jaws as they are) if not there; False when time ran out."""
    q = w.q()
    if np.max(np.abs(q - w.park)) < 1e-3:
        return True
    return _follow(w, plan_trajectory(q, w.park, w.arm.limits), None, time_limit_s, [])


def _hold(w: _World, seconds: float) -> list[int]:
    cuts: list[int] = []
    for _ in range(round(seconds / w.model.opt.timestep)):
        _step(w, cuts)
    return cuts


def _in_bin(model: mujoco.MjModel, data: mujoco.MjData, p: np.ndarray) -> bool:
    site = model.site(f"{BIN_PREFIX}inside").id
    local = data.site_xmat[site].reshape(3, 3).T @ (p - data.site_xpos[site])
    return bool(np.all(np.abs(local) <= model.site_size[site]))


def _bin_drop_world(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """Where the cut point opens over the bin (world frame) [m]."""
    site = model.site(f"{BIN_PREFIX}inside").id
    p = data.site_xpos[site].copy()
    p[2] = p[2] - model.site_size[site][2] + DROP_HEIGHT_M
    return p


def _park_pose(
    arm: Arm, model: mujoco.MjModel, data: mujoco.MjData, T: tuple[np.ndarray, np.ndarray]
) -> np.ndarray:
    R, t = T
    res = solve_ik(arm, R.T @ (_bin_drop_world(model, data) - t), pitch=0.0)
    if not res.success:
        raise HarvestError(f"the drop pose over the bin is unreachable: {res.reason}")
    return res.q


def _setup(scenario: Scenario, seed: int, video: bool) -> _World:
    scene = build_scene(scenario, seed)
    model = scene.compile()
    data = mujoco.MjData(model)
    arm = Arm.load()
    arm_joints = [f"{ARM_PREFIX}{n}" for n in arm.joint_names]
    arm_qpos = np.array([model.jnt_qposadr[model.joint(j).id] for j in arm_joints])
    act = np.array([model.actuator(a).id for a in ARM_ACTUATORS])
    clipper_act = model.actuator(CLIPPER_ACTUATOR).id
    mujoco.mj_forward(model, data)
    base = model.body(f"{ARM_PREFIX}base").id
    T = (data.xmat[base].reshape(3, 3).copy(), data.xpos[base].copy())
    # Start parked over the bin, jaws open: the pose every harvest ends in and every perception
    # looks from (the forearm stands in a corner of the right camera, over the ground:
    # docs/harvest.md).
    park = _park_pose(arm, model, data, T)
    data.qpos[arm_qpos] = park
    data.ctrl[act] = park
    data.ctrl[clipper_act] = arm.clipper.open
    settle(model, data, scenario.episode.settle_s)
    cams = scenario.cameras
    renderer = SceneRenderer(model, cams.width, cams.height, shadows=cams.shadows)
    rig = rig_from_model(model, data, scene.rig_cameras, cams.width, cams.height)
    key_light = model.light("sun").id
    video_renderer = SceneRenderer(model, *VIDEO_SIZE, shadows=False) if video else None
    return _World(
        scene=scene,
        model=model,
        data=data,
        arm=arm,
        cutter=Cutter(model, scene),
        log=ContactLog(),
        rig=rig,
        renderer=renderer,
        noise_rng=streams(seed)["noise"],
        T_world_arm=T,
        arm_qpos=arm_qpos,
        act=act,
        clipper_act=clipper_act,
        clipper_sensors=tuple(  # type: ignore[arg-type]
            int(model.sensor_adr[model.sensor(f"{ARM_PREFIX}{n}").id])
            for n in ("jaw_gap", "jaw_left", "jaw_right")
        ),
        events=sorted(scenario.events, key=lambda e: e.time_s),
        key_light=key_light,
        base_light=model.light_diffuse[key_light].copy(),
        video=[] if video else None,
        video_renderer=video_renderer,
        strategy=strategy(scenario),
        park=park,
    )


def _associate(truth: list[BloomTruth], points: list[np.ndarray], crop: str) -> dict[int, int]:
    """Truth index -> estimate index, one to one, within a gate (scoring only)."""
    if not truth or not points:
        return {}
    T = np.array([t.position for t in truth])
    P = np.array(points)
    gate = np.array(
        [max(0.04, 1.5 * t.radius) + (0.02 if crop == "litchi" else 0.0) for t in truth]
    )
    cost = np.linalg.norm(T[:, None, :] - P[None, :, :], axis=2)
    big = 1e6
    rows, cols = linear_sum_assignment(np.where(cost <= gate[:, None], cost, big))
    return {int(r): int(c) for r, c in zip(rows, cols, strict=True) if cost[r, c] <= gate[r]}


def _nearest_unit(truth: list[BloomTruth], p: np.ndarray, crop: str) -> int | None:
    """The unit a target was meant for: the nearest within the association gate, or None."""
    got = _associate(truth, [p], crop)
    if not got:
        return None
    return next(iter(got))


def _detected(truth: list[BloomTruth], loc: Localization, rig: Rig) -> list[bool]:
    """Whether some camera's segmentation has a region on each unit (scoring only)."""

    def covered(uv: np.ndarray, seg: Segmentation) -> bool:
        return any(
            r.bbox[0] - 2 <= uv[0] <= r.bbox[2] + 2 and r.bbox[1] - 2 <= uv[1] <= r.bbox[3] + 2
            for r in seg.regions
        )

    out = []
    for t in truth:
        pts = np.array(t.fruit_positions or (t.position,))
        out.append(
            any(
                covered(uv, seg)
                for cam, seg in zip(rig.cameras, loc.segmentations, strict=True)
                for uv in cam.project(pts)
            )
        )
    return out


# Estimates farther than this from the truth are called mislocalised when the cut missed [m].
MISLOCALISED_MM = 15.0


def _score(
    w: _World,
    scenario: Scenario,
    first: Localization,
    first_targets: list[HarvestTarget],
    last_targets: list[HarvestTarget],
    attempts: list[_Attempt],
    timed_out: bool,
    error: str | None,
) -> tuple[list[BloomResult], int, int]:
    truth = scene_truth(w.model, w.data, w.scene, None)
    initial = w.truth0
    crop = scenario.crop
    # Association against the initial scene (where the units were when first seen).
    est_points = [np.array(a.target.position) for a in attempts]
    first_points = [np.array(t.position) for t in first_targets]
    last_seen = _associate(initial, [np.array(t.position) for t in last_targets], crop)
    intended = [_nearest_unit(initial, p, crop) for p in est_points]
    # Each unit's last attempt (a retry supersedes the first try).
    by_attempt = {i: k for k, i in enumerate(intended) if i is not None}
    by_first = _associate(initial, first_points, crop)
    detected = _detected(initial, first, w.rig)
    cut_by = {i: a for a in attempts for i in a.cut}
    results = []
    for i, (t0, t1) in enumerate(zip(initial, truth, strict=True)):
        a = attempts[by_attempt[i]] if i in by_attempt else None
        est = (
            np.array(a.target.position)
            if a
            else (first_points[by_first[i]] if i in by_first else None)
        )
        cut = not bool(w.data.eq_active[w.cutter.weld[i]])
        in_bin = cut and _in_bin(w.model, w.data, np.array(t1.position))
        err = float(np.linalg.norm(est - np.array(t0.position)) * 1e3) if est is not None else None
        matched = est is not None
        failure = None
        if not (cut and in_bin):
            if a is not None and a.failure is not None:
                failure = a.failure
            elif cut:
                failure = "dropped"
            elif a is not None and a.end_s is not None:
                failure = (
                    "mislocalised" if err is not None and err > MISLOCALISED_MM else "missed_cut"
                )
            elif a is not None or (matched and (timed_out or error)):
                failure = "error" if error else "timeout"
            elif matched and i not in last_seen:
                failure = "unmatched"  # matched at first, lost by later looks (e.g. a camera shift)
            elif matched:
                # Seen in 3D but never tried: its target fell onto another unit's (within
                # SAME_UNIT_M of one already tried), unless time ran out first.
                failure = "timeout" if timed_out else "mislocalised"
            else:
                failure = "unmatched" if detected[i] else "not_detected"
        owner = cut_by.get(i)
        cycle = (
            round(owner.end_s - owner.start_s, 4)
            if owner is not None and owner.end_s is not None and cut and in_bin
            else None
        )
        results.append(
            BloomResult(
                id=t0.id,
                true_position=t0.position,
                estimated_position=_rounded(est),
                error_mm=round(err, 3) if err is not None else None,
                detected=detected[i] or matched,
                matched=matched,
                attempted=a is not None,
                cut=cut,
                in_bin=in_bin,
                failure=failure,
                cycle_time_s=cycle,
            )
        )
    false_targets = len(first_points) - len(by_first)
    knocked = sum(1 for k, a in enumerate(attempts) for i in a.cut if intended[k] != i)
    return results, false_targets, knocked


def _rounded(v: np.ndarray | None) -> tuple[float, float, float] | None:
    if v is None:
        return None
    return (round(float(v[0]), 6), round(float(v[1]), 6), round(float(v[2]), 6))


ProgressFn = Callable[[int, int, str], None]


def run_episode(
    scenario: Scenario,
    seed: int,
    out: Path | None = None,
    video: bool = False,
    progress: ProgressFn | None = None,
) -> EpisodeResult:
    """Run one harvest episode and score it.

    Args:
        scenario: The scenario (validated).
        seed: The seed of the scene, lighting and noise.
        out: Where to write overlay PNGs and, with `video`, episode.mp4 (None: nowhere).
        video: Record the overview camera.
        progress: Called as progress(done, total, message) after each attempt.

    Returns:
        The result; a failure inside the episode is recorded in it, not raised.
    """
    wall0 = time.perf_counter()
    w = _setup(scenario, seed, video)
    try:
        return _run(w, scenario, seed, out, progress, wall0)
    finally:
        w.renderer.close()
        if w.video_renderer is not None:
            w.video_renderer.close()


def _drop_position(w: _World) -> np.ndarray:
    return w.to_arm(_bin_drop_world(w.model, w.data))


def _run(
    w: _World,
    scenario: Scenario,
    seed: int,
    out: Path | None,
    progress: ProgressFn | None,
    wall0: float,
) -> EpisodeResult:
    crop = scenario.crop
    limit = scenario.episode.time_limit_s
    harvester = tuple(float(x) for x in w.T_world_arm[1])
    w.truth0 = scene_truth(w.model, w.data, w.scene, None)
    first, images = _perceive(w, crop, scenario)
    first_targets = _harvest_targets(w, scenario, first, harvester)
    if out is not None:
        _write_overlays(out, images, w.rig, first)
    pending = list(first_targets)
    last_targets = list(first_targets)
    memory = list(first_targets)  # every unit seen so far, at its latest estimate
    attempts: list[_Attempt] = []
    tried: list[np.ndarray] = []
    drop = _drop_position(w)
    timed_out = False
    error: str | None = None
    try:
        while pending:
            if w.data.time >= limit:
                timed_out = True
                break
            t0 = time.perf_counter()
            cut_now = w.to_arm(w.data.site_xpos[w.model.site(f"{ARM_PREFIX}cut_point").id])
            order = order_targets([w.to_arm(np.array(t.cut)) for t in pending], start=cut_now)
            target = pending.pop(order[0])
            seen_before = _tries(tried, target)
            if seen_before:
                target = deeper(target, harvester, w.strategy.retry_deeper_m)
            tried.append(np.array(target.position))
            attempt = _Attempt(target=target, start_s=float(w.data.time))
            w.target = _nearest_unit(w.truth0, np.array(target.position), crop)
            attempts.append(attempt)
            cfg = w.strategy.retry if seen_before else w.strategy.first
            try:
                plan = plan_harvest(
                    w.arm,
                    w.q(),
                    w.to_arm(np.array(target.cut)),
                    drop,
                    clipper_start=float(w.data.ctrl[w.clipper_act]),
                    config=cfg,
                )
            except (PlanningError, RobotError):
                attempt.failure = "unreachable"
                w.wall["planning"] += time.perf_counter() - t0
                continue
            w.wall["planning"] += time.perf_counter() - t0
            cuts, finished, attempt.regrips = _execute(w, plan, drop, cfg, limit)
            attempt.cut = cuts
            if not finished:
                timed_out = True
                break
            attempt.end_s = float(w.data.time)
            # The drop pose may be another IK branch than the park pose (an arm over the top
            # stands in the cameras' view): go back to park before looking again.
            if not _park(w, limit):
                timed_out = True
                break
            if progress is not None:
                progress(len(attempts), len(attempts) + len(pending), target_label(attempt))
            # The scene changed: look again; keep what is new or tried fewer times than allowed.
            loc, _ = _perceive(w, crop, scenario)
            fresh = _harvest_targets(w, scenario, loc, harvester)
            last_targets = fresh
            pending = [t for t in fresh if _tries(tried, t) < w.strategy.max_attempts]
            # A unit seen before but not in this look (a match that flickers with the noise
            # and the changed scene) stays a target until tried once.
            pending += [t for t in _unseen(memory, fresh) if _tries(tried, t) == 0]
            memory = _remember(memory, fresh)
        cuts = _hold(w, FINAL_SETTLE_S)
        if attempts:
            attempts[-1].cut += cuts
    except HarvestError as exc:
        error = str(exc)
    except Exception:  # an episode never takes the run down with it
        error = traceback.format_exc(limit=4)
    if error is not None and attempts and attempts[-1].end_s is None:
        attempts[-1].failure = "error"
    blooms, false_targets, knocked = _score(
        w, scenario, first, first_targets, last_targets, attempts, timed_out, error
    )
    wall = dict(w.wall)
    wall["other"] = max(0.0, time.perf_counter() - wall0 - sum(wall.values()))
    summary = summarise(blooms, false_targets, knocked, float(w.data.time), w.log.counts(), wall)
    if out is not None and w.video is not None:
        write_video(out / "episode.mp4", w.video)
    return EpisodeResult(
        scenario=scenario.to_dict(), seed=seed, blooms=tuple(blooms), summary=summary, error=error
    )


def _harvest_targets(
    w: _World, scenario: Scenario, loc: Localization, harvester: tuple[float, ...]
) -> list[HarvestTarget]:
    """The units to harvest from one look's localisation (`harvester`: the arm base, world)."""
    return harvest_targets(
        loc.targets,
        scenario.crop,
        scenario.plant,
        harvester,
        views=(loc.segmentations, w.rig),
        depth_bias_m=w.strategy.depth_bias_m,
    )


def _same_unit(t: HarvestTarget, places: list[np.ndarray]) -> int:
    """How many of these places are the unit at this target's place (within SAME_UNIT_M)."""
    p = np.array(t.position)
    return sum(1 for q in places if np.linalg.norm(p - q) <= SAME_UNIT_M)


def _near(t: HarvestTarget, others: list[HarvestTarget]) -> bool:
    return _same_unit(t, [np.array(o.position) for o in others]) > 0


def _unseen(memory: list[HarvestTarget], fresh: list[HarvestTarget]) -> list[HarvestTarget]:
    """The remembered units that no fresh target stands for."""
    return [m for m in memory if not _near(m, fresh)]


def _remember(memory: list[HarvestTarget], fresh: list[HarvestTarget]) -> list[HarvestTarget]:
    """The fresh targets, and the remembered units they do not stand for."""
    return fresh + _unseen(memory, fresh)


def _tries(tried: list[np.ndarray], t: HarvestTarget) -> int:
    """How often a unit at this target's place was tried already."""
    return _same_unit(t, tried)


def target_label(a: _Attempt) -> str:
    """A short progress message for an attempt."""
    return "cut" if a.cut else "missed"


def _write_overlays(out: Path, images: list[np.ndarray], rig: Rig, loc: Localization) -> None:
    from vision.overlay import draw_localization

    out.mkdir(parents=True, exist_ok=True)
    pixels = [list(zip(t.cameras, t.pixels, strict=True)) for t in loc.targets]
    drawn = draw_localization(images, rig.cameras, loc.segmentations, pixels)
    for name, img in zip(rig.names, drawn, strict=True):
        cv2.imwrite(str(out / f"overlay_{name}.png"), img)


def write_video(path: Path, frames: list[np.ndarray]) -> None:
    """Frames (RGB) as an MP4 at VIDEO_FPS."""
    if not frames:
        return
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), VIDEO_FPS, (w, h))
    try:
        for f in frames:
            writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    finally:
        writer.release()
