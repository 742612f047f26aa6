"""Scene assembly: scenario + seed -> MJCF (dm_control.mjcf) with the arm, bin, plant, rig, lights.

World frame: the arm base at the origin, z up, the plant in front along +x, the bin beside the arm
at -y, the camera rig on a mast behind the arm looking at the plant. The arm is mounted yawed by
-90 deg, so its zero pose (outstretched along its own +x) points over the bin, out of the plant
and out of the cameras' view: the model's initial state is a safe one.

Collision classes (contype / conaffinity bits; the arm MJCF uses the same scheme):
  1 world rigid (floor, bin)   2 arm   4 blooms   8 leaves (soft)   16 stems and branches
The arm touches everything; blooms touch the floor, bin and arm; leaves and stems only the arm.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from dm_control import mjcf

from sim.errors import SceneError
from sim.plants.litchi import build_litchi
from sim.plants.rose import build_rose
from sim.plants.spec import BloomSpec, GeomSpec, PlantSpec
from sim.scenario import CameraConfig, ClipperConfig, LightingConfig, PlantConfig, Scenario
from sim.seeding import streams

ASSETS_DIR = Path(
    os.environ.get("HARVEST_ASSETS", Path(__file__).resolve().parent.parent / "assets")
)
ARM_XML = ASSETS_DIR / "arm" / "arm.xml"
BIN_XML = ASSETS_DIR / "bin" / "bin.xml"

ARM_PREFIX = "arm/"
BIN_PREFIX = "bin/"
ARM_MOUNT_YAW = -np.pi / 2  # arm +x = world -y: its zero pose points over the bin
BIN_POSITION = (0.0, -0.6, 0.0)
OVERVIEW_CAMERA = "overview"

# One explicit registry of plant generators.
PLANT_BUILDERS: dict[str, Callable[[PlantConfig, np.random.Generator], PlantSpec]] = {
    "rose": build_rose,
    "litchi": build_litchi,
}

# Densities [kg/m^3]: a Damask rose bloom weighs a few grams, a litchi fruit ~20 g.
_DENSITY = {"flower": 300.0, "sepal": 700.0, "peduncle": 1000.0, "fruit": 1050.0, "pedicel": 900.0}
# Collision bits (contype): world and bin, arm, blooms, leaves, stems. The arm's conaffinity
# (assets/arm/arm.xml: 29) takes world, blooms, leaves and stems.
WORLD_BIT, ARM_BIT, BLOOM_BIT, LEAF_BIT, STEM_BIT = 1, 2, 4, 8, 16
# Plant stems thinner than this are flexible shoots, thicker ones rigid canes and branches [m].
SHOOT_RADIUS_M = 0.004
_WELD_SOLREF = (0.005, 1.0)  # stiff stem: a 100 g cluster sags < 1 mm
# A cane's root damping per unit of its stiffness [s]: a pushed cane settles in a few swings.
CANE_DAMPING_S = 0.05


@dataclass(frozen=True)
class Scene:
    """A built scene: the MJCF root and what later stages need to know about it.

    Attributes:
        root: The dm_control MJCF model.
        scenario: The scenario it was built from.
        seed: The seed it was built from.
        plant: The plant's plain-data description.
        rig_cameras: Names of the rig's cameras in the compiled model, in rig order.
        clipper_camera: Name of the clipper camera, if any.
        bloom_bodies: Body names of the harvestable units, in bloom order.
        welds: Names of the weld equalities (the stems), in bloom order.
        light_intensity: The key light's diffuse intensity as drawn for this seed.
    """

    root: mjcf.RootElement
    scenario: Scenario
    seed: int
    plant: PlantSpec
    rig_cameras: tuple[str, ...]
    clipper_camera: str | None
    bloom_bodies: tuple[str, ...]
    welds: tuple[str, ...]
    light_intensity: float

    def to_xml(self) -> str:
        """The scene as a standalone MJCF string (no external assets)."""
        return str(self.root.to_xml_string())

    def compile(self) -> mujoco.MjModel:
        """Compile the scene into a MuJoCo model."""
        model = mujoco.MjModel.from_xml_string(self.to_xml(), self.root.get_assets())
        balance_canes(model)
        return model


def balance_canes(model: mujoco.MjModel) -> None:
    """Pre-load each cane's root spring by the weight of the units welded to it, so that the
    shrub as generated is at rest (the canes themselves are weightless, `_add_plant`).

    A ball joint's spring pulls towards `qpos_spring`, the built pose unless changed here; the
    units' weight would otherwise bend a cane a few mrad before the cameras look.
    """
    springs = {
        int(model.jnt_bodyid[j]): j
        for j in range(model.njnt)
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL and model.jnt_stiffness[j] > 0
    }
    if not springs:  # a fixed plant: nothing to balance (and no MjData to allocate)
        return
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    torque = {body: np.zeros(3) for body in springs}
    for e in range(model.neq):
        cane, unit = int(model.eq_obj1id[e]), int(model.eq_obj2id[e])
        if model.eq_type[e] == mujoco.mjtEq.mjEQ_WELD and cane in springs:
            arm = data.xipos[unit] - data.xanchor[springs[cane]]
            torque[cane] += np.cross(arm, model.body_subtreemass[unit] * model.opt.gravity)
    for cane, j in springs.items():
        # a spring rest pose turned by -torque / k balances it (cane frame = world frame here)
        quat = np.array([1.0, 0.0, 0.0, 0.0])
        mujoco.mju_quatIntegrate(quat, -torque[cane] / model.jnt_stiffness[j], 1.0)
        adr = model.jnt_qposadr[j]
        model.qpos_spring[adr : adr + 4] = quat


def _add_defaults(root: mjcf.RootElement) -> None:
    stem = root.default.add("default", dclass="stem")
    stem.geom.set_attributes(
        contype=STEM_BIT, conaffinity=0, condim=3, group=0, friction=[0.8, 0.02, 0.001]
    )
    leaf = root.default.add("default", dclass="leaf")
    # Soft leaves: they hide blooms from the cameras but barely push back on the arm. priority
    # makes their soft solver parameters win over the arm's in a contact.
    leaf.geom.set_attributes(
        contype=LEAF_BIT, conaffinity=0, condim=1, group=1, priority=2,
        solref=[0.2, 1.0], solimp=[0.0001, 0.001, 0.01, 0.5, 2.0], margin=0.0,
    )  # fmt: skip
    # Thin shoots (bloom stems, laterals, cane tips) bend out of the clipper's way: a compliant
    # contact that resists and is counted as damage, but does not stop the arm dead as a cane does.
    shoot = root.default.add("default", dclass="shoot")
    shoot.geom.set_attributes(
        contype=STEM_BIT, conaffinity=0, condim=3, group=0, priority=1, friction=[0.5, 0.01, 0.001],
        solref=[0.06, 1.0], solimp=[0.05, 0.6, 0.02, 0.5, 2.0],
    )  # fmt: skip
    bloom = root.default.add("default", dclass="bloom")
    bloom.geom.set_attributes(
        contype=BLOOM_BIT,
        conaffinity=WORLD_BIT | ARM_BIT,
        condim=4,
        group=2,
        friction=[1.0, 0.02, 0.001],
    )


def _add_world(root: mjcf.RootElement, scenario: Scenario) -> None:
    cams = scenario.cameras
    glob = root.visual.get_children("global")
    glob.offwidth = max(1280, cams.width)
    glob.offheight = max(960, cams.height)
    root.visual.quality.shadowsize = 2048
    # Tessellation of the ~600 ellipsoids and ~220 capsules of a plant. MuJoCo's 28 x 16 makes
    # the vertex work, paid three times with shadows, the main cost on llvmpipe: 16 x 8 renders
    # a 640x480 rig view in 186 instead of 495 ms on one core with images 1.2 grey levels
    # apart on average (below the sensor noise, sigma 2), facets not visible at 0.9 m. Rendering
    # only: collisions use the exact shapes.
    root.visual.quality.numslices = 16
    root.visual.quality.numstacks = 8
    root.visual.quality.offsamples = 4 if cams.msaa else 0
    root.visual.map.znear = 0.01
    root.asset.add(
        "texture", name="sky", type="skybox", builtin="gradient",
        rgb1=[0.62, 0.76, 0.92], rgb2=[0.95, 0.96, 0.98], width=256, height=256,
    )  # fmt: skip
    root.asset.add(
        "texture", name="soil", type="2d", builtin="flat", rgb1=[0.36, 0.27, 0.18],
        rgb2=[0.22, 0.16, 0.1], mark="random", random=0.35, width=512, height=512,
    )  # fmt: skip
    root.asset.add("material", name="soil", texture="soil", texrepeat=[6, 6], specular=0.05)
    root.asset.add("material", name="mast", rgba=[0.2, 0.2, 0.22, 1.0])
    root.worldbody.add(
        "geom", name="floor", type="plane", size=[4, 4, 0.1], material="soil",
        contype=WORLD_BIT, conaffinity=ARM_BIT | BLOOM_BIT, condim=3, friction=[1.0, 0.02, 0.001],
    )  # fmt: skip


def _add_lights(root: mjcf.RootElement, cfg: LightingConfig, rng: np.random.Generator) -> float:
    intensity = cfg.intensity * max(0.0, 1.0 + rng.uniform(-1.0, 1.0) * cfg.intensity_jitter)
    az = np.deg2rad(cfg.azimuth_deg + rng.uniform(-1.0, 1.0) * cfg.direction_jitter_deg)
    el = np.deg2rad(
        np.clip(cfg.elevation_deg + rng.uniform(-1.0, 1.0) * cfg.direction_jitter_deg, 5, 90)
    )
    # Azimuth 0: the light comes from behind the rig (from -x), shining towards +x.
    towards = -np.array([-np.cos(el) * np.cos(az), -np.cos(el) * np.sin(az), np.sin(el)])
    root.visual.headlight.ambient = [cfg.ambient] * 3
    root.visual.headlight.diffuse = [0.08, 0.08, 0.08]
    root.visual.headlight.specular = [0.0, 0.0, 0.0]
    root.worldbody.add(
        "light", name="sun", type="directional", dir=towards.tolist(), castshadow=True,
        diffuse=(intensity * np.array([1.0, 0.97, 0.9])).tolist(), specular=[0.15] * 3,
        pos=[0.0, 0.0, 3.0],
    )  # fmt: skip
    root.worldbody.add(
        "light", name="sky_fill", type="directional", dir=[0.2, 0.3, -1.0], castshadow=False,
        diffuse=(0.25 * intensity * np.array([0.85, 0.9, 1.0])).tolist(), specular=[0.0] * 3,
        pos=[0.0, 0.0, 3.0],
    )  # fmt: skip
    return float(intensity)


def _axes(forward: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The right and up axes of a camera looking along `forward` with its rows level."""
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-6:
        raise SceneError("cameras.look_at_m is straight above or below the rig; tilt it")
    right /= np.linalg.norm(right)
    return right, np.cross(right, forward)


def camera_poses(cfg: CameraConfig) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, position, xyaxes) of each rig camera, looking at `look_at_m`: all parallel to the
    rig's axis, or with `converge` each aimed at it.

    Stereo: "left" and "right", `baseline_mm` apart along the camera x axis. Multi: layers one
    above another (`layer_spacing_mm`, each `layer_depth_mm` farther back), cameras in a layer
    `baseline_mm` apart, named cam0..cam{n-1} from the top layer, left to right.
    """
    centre, target = np.array(cfg.position_m), np.array(cfg.look_at_m)
    forward = (target - centre) / np.linalg.norm(target - centre)
    right, up = _axes(forward)
    b = cfg.baseline_mm / 1000.0
    if cfg.layout == "stereo":
        places = [("left", centre - 0.5 * b * right), ("right", centre + 0.5 * b * right)]
    else:
        places = []
        per_layer = np.array_split(np.arange(cfg.count), cfg.layers)
        for layer, idx in enumerate(per_layer):
            dz = (0.5 * (cfg.layers - 1) - layer) * cfg.layer_spacing_mm / 1000.0
            back = layer * cfg.layer_depth_mm / 1000.0
            for k, i in enumerate(idx):
                dx = (k - 0.5 * (len(idx) - 1)) * b
                places.append((f"cam{i}", centre + dx * right + dz * up - back * forward))
    parallel = np.concatenate([right, up])
    return [
        (name, pos, np.concatenate(_axes(target - pos)) if cfg.converge else parallel)
        for name, pos in places
    ]


def _add_rig(root: mjcf.RootElement, cfg: CameraConfig) -> tuple[str, ...]:
    poses = camera_poses(cfg)
    lowest = min(p[2] for _, p, _ in poses)
    mast_x = min(p[0] for _, p, _ in poses) - 0.06
    root.worldbody.add(
        "geom", name="mast", type="cylinder", size=[0.02, 0.5 * lowest],
        pos=[mast_x, float(np.mean([p[1] for _, p, _ in poses])), 0.5 * lowest],
        material="mast", contype=WORLD_BIT, conaffinity=ARM_BIT,
    )  # fmt: skip
    for name, pos, xyaxes in poses:
        root.worldbody.add(
            "camera", name=name, pos=pos.tolist(), xyaxes=xyaxes.tolist(), fovy=cfg.fovy_deg
        )
    return tuple(name for name, _, _ in poses)


def _add_overview_camera(root: mjcf.RootElement, plant: PlantSpec) -> None:
    target = np.array(plant.base) + np.array([-0.25, -0.25, 0.55])
    pos = np.array([-1.1, -1.6, 1.45])
    forward = (target - pos) / np.linalg.norm(target - pos)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    root.worldbody.add(
        "camera", name=OVERVIEW_CAMERA, pos=pos.tolist(), xyaxes=[*right, *up], fovy=50.0
    )


def _geom_attrs(g: GeomSpec, origin: np.ndarray | None = None) -> dict[str, object]:
    """MJCF attributes of a geom: type, size, colour and placement (relative to `origin`, the
    position of the plant body that holds it, when given)."""
    attrs: dict[str, object] = {"type": g.type, "size": list(g.size), "rgba": list(g.rgba)}
    o = np.zeros(3) if origin is None else origin
    if g.fromto is not None:
        attrs["fromto"] = [float(x) for x in np.asarray(g.fromto) - np.tile(o, 2)]
    else:
        attrs["pos"], attrs["quat"] = [float(x) for x in np.asarray(g.pos) - o], list(g.quat)
    return attrs


def _plant_body(part: int) -> str:
    """The name of the plant body holding part `part` (`GeomSpec.part`)."""
    return "plant" if part == 0 else f"cane_{part}"


def _add_plant(
    root: mjcf.RootElement, plant: PlantSpec, cane_stiffness: float
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    body = root.worldbody.add("body", name="plant")
    flexible = cane_stiffness > 0 and len(plant.canes) > 0
    holders = [body]
    origins = [np.zeros(3)]
    if flexible:
        for k, origin in enumerate(plant.canes, start=1):
            # Weightless (gravcomp): the shrub stands as built, so the cameras see the scene
            # the plant was generated as; only what pushes a cane (the arm) bends it.
            cane = body.add("body", name=_plant_body(k), pos=list(origin), gravcomp=1.0)
            cane.add(
                "joint",
                name=f"{_plant_body(k)}_root",
                type="ball",
                stiffness=cane_stiffness,
                damping=CANE_DAMPING_S * cane_stiffness,
            )
            holders.append(cane)
            origins.append(np.asarray(origin, float))
    for i, g in enumerate(plant.geoms):
        part = g.part if flexible else 0
        attrs = _geom_attrs(g, origins[part])
        thin = g.size[0] < SHOOT_RADIUS_M
        dclass = "leaf" if g.role == "leaf" else ("shoot" if thin else "stem")
        holders[part].add("geom", name=f"{g.role}_{i}", dclass=dclass, **attrs)
    bodies, welds = [], []
    for bloom in plant.blooms:
        bodies.append(_add_bloom(root, bloom))
        weld = f"stem_{bloom.id}"
        # The anchor sits on the stem at the cut point (in the bloom's frame): anchored at a
        # body origin far away, the weld would let the bloom swing about that distant point.
        root.equality.add(
            "weld",
            name=weld,
            body1=_plant_body(bloom.part if flexible else 0),
            body2=bloom.id,
            anchor=list(bloom.cut_point),
            solref=list(_WELD_SOLREF),
        )
        welds.append(weld)
    return tuple(bodies), tuple(welds)


def _add_bloom(root: mjcf.RootElement, bloom: BloomSpec) -> str:
    body = root.worldbody.add("body", name=bloom.id, pos=list(bloom.pos), quat=list(bloom.quat))
    body.add("freejoint", name=f"{bloom.id}_free")
    for i, g in enumerate(bloom.geoms):
        attrs = _geom_attrs(g)
        if g.role == "pedicel":
            # Hair-thin fruit stalks bend around anything; pinched as rigid capsules between
            # the pads they would be squeezed out violently.
            attrs["contype"], attrs["conaffinity"] = 0, 0
        body.add(
            "geom",
            name=f"{bloom.id}_{g.role}_{i}",
            dclass="bloom",
            density=_DENSITY[g.role],
            **attrs,
        )
    body.add(
        "site",
        name=f"{bloom.id}_cut",
        pos=list(bloom.cut_point),
        size=[0.003],
        rgba=[1, 1, 0, 0.5],
        group=4,
    )
    return bloom.id


def _attach_asset(root: mjcf.RootElement, path: Path, model_name: str) -> mjcf.RootElement:
    if not path.is_file():
        raise SceneError(f"asset {path} is missing (set HARVEST_ASSETS to the assets/ folder)")
    child = mjcf.from_path(str(path))
    child.model = model_name
    for key in child.keyframe.all_children():
        key.remove()  # keyframes of parts would not match the scene's qpos
    return child


def _fit_clipper(arm: mjcf.RootElement, clipper: ClipperConfig) -> None:
    """The scenario's clipper drive and pads on the arm asset: each jaw gets half the mean
    half-gap tendon's force (its joints' coefficients are 0.5)."""
    drive = arm.find("actuator", "clipper")
    drive.forcerange = [-2.0 * clipper.grip_force_n, 2.0 * clipper.grip_force_n]
    pad = arm.find("default", "pad").geom
    pad.friction = [clipper.pad_friction, *(float(f) for f in pad.friction[1:])]


def build_scene(scenario: Scenario, seed: int) -> Scene:
    """Build the MJCF scene of a scenario for one seed (a pure function of both)."""
    rng = streams(seed)
    plant = PLANT_BUILDERS[scenario.crop](scenario.plant, rng["plant"])

    root = mjcf.RootElement(model=f"harvest_{scenario.name}_{seed}")
    root.compiler.angle = "radian"
    root.compiler.autolimits = True
    root.option.timestep = scenario.episode.physics_dt_s
    root.option.integrator = "implicitfast"
    root.option.cone = "elliptic"
    root.option.impratio = 10
    root.size.memory = "64M"
    _add_defaults(root)
    _add_world(root, scenario)
    intensity = _add_lights(root, scenario.lighting, rng["lighting"])

    arm = _attach_asset(root, ARM_XML, ARM_PREFIX.rstrip("/"))
    _fit_clipper(arm, scenario.clipper)
    clipper_cam = None
    if scenario.cameras.clipper_camera:
        clipper = arm.find("body", "clipper")
        clipper.add(
            "camera", name="clipper_cam", pos=[-0.02, 0.0, 0.045], fovy=70.0,
            xyaxes=[0.0, -1.0, 0.0, 0.45, 0.0, 0.89],
        )  # fmt: skip
        clipper_cam = ARM_PREFIX + "clipper_cam"
    root.attach(arm).euler = [0.0, 0.0, ARM_MOUNT_YAW]
    root.attach(_attach_asset(root, BIN_XML, BIN_PREFIX.rstrip("/"))).pos = list(BIN_POSITION)

    rig = _add_rig(root, scenario.cameras)
    _add_overview_camera(root, plant)
    bodies, welds = _add_plant(root, plant, scenario.plant.cane_stiffness_nm_per_rad)
    return Scene(
        root=root,
        scenario=scenario,
        seed=seed,
        plant=plant,
        rig_cameras=rig,
        clipper_camera=clipper_cam,
        bloom_bodies=bodies,
        welds=welds,
        light_intensity=intensity,
    )
