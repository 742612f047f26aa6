"""The scenario schema, in one place: what a harvest scenario may say, with its defaults and ranges.

A scenario is a TOML file (see scenarios/) or an embedded default per crop. Validation names the
offending key (`cameras.baseline_mm: Input should be greater than 0`) and raises `ScenarioError`,
which the CLI turns into one line and exit status 2.

World frame: the arm base at the origin, z up, the plant in front of the arm along +x.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from sim.errors import ScenarioError

Crop = Literal["rose", "litchi"]
Vec3 = tuple[float, float, float]
Range = tuple[float, float]

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"


class _Section(BaseModel):
    """A strict, immutable config section: unknown keys and wrong types are errors."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


def _check_range(value: Range, name: str) -> Range:
    lo, hi = value
    if lo > hi:
        raise ValueError(f"{name} must be [low, high] with low <= high, got [{lo}, {hi}]")
    return value


class PlantConfig(_Section):
    """The plant in front of the arm.

    Attributes:
        blooms: Harvestable units: rose blooms, or litchi fruit clusters.
        distance_m: Distance of the plant's stem base from the arm base along +x [m].
        lateral_m: Offset of the plant along y [m].
        bloom_height_m: Range of bloom (cluster) centre heights above the ground [m].
        canopy_radius_m: Horizontal radius within which blooms and leaves are placed [m].
        leaves: Number of leaves (rose leaflets; litchi leaves), they occlude the cameras' view.
        bloom_radius_m: Range of bloom radii (rose) or single-fruit radii (litchi) [m].
        fruits_per_cluster: Range of fruit per litchi cluster (ignored for roses).
        min_spacing_m: Smallest distance between two bloom centres [m].
        cane_stiffness_nm_per_rad: How a rose cane resists being pushed aside: each cane, with
            its laterals, leaves and bloom stems, bends about its root on a spring of this
            stiffness [N m/rad]. 0: the whole shrub is one fixed body. Ignored for litchi (a
            tree's branches are fixed).
    """

    blooms: int = Field(10, ge=1, le=200)
    distance_m: float = Field(0.62, ge=0.2, le=2.0)
    lateral_m: float = Field(0.0, ge=-1.0, le=1.0)
    bloom_height_m: Range = (0.5, 1.0)
    canopy_radius_m: float = Field(0.25, gt=0.02, le=1.0)
    leaves: int = Field(320, ge=0, le=3000)
    bloom_radius_m: Range = (0.026, 0.036)
    fruits_per_cluster: tuple[int, int] = (3, 6)
    min_spacing_m: float = Field(0.09, ge=0.0, le=0.5)
    cane_stiffness_nm_per_rad: float = Field(0.0, ge=0.0, le=1e4)

    @model_validator(mode="after")
    def _ranges(self) -> PlantConfig:
        _check_range(self.bloom_height_m, "bloom_height_m")
        _check_range(self.bloom_radius_m, "bloom_radius_m")
        lo, hi = self.fruits_per_cluster
        if not 1 <= lo <= hi <= 12:
            raise ValueError("fruits_per_cluster must be [low, high] with 1 <= low <= high <= 12")
        if self.bloom_height_m[0] < 0.05 or self.bloom_height_m[1] > 2.5:
            raise ValueError("bloom_height_m must lie within [0.05, 2.5] m")
        if self.bloom_radius_m[0] <= 0.003 or self.bloom_radius_m[1] > 0.1:
            raise ValueError("bloom_radius_m must lie within (0.003, 0.1] m")
        return self


class CameraConfig(_Section):
    """The camera rig mounted on the harvester.

    Attributes:
        layout: "stereo" (a horizontal pair) or "multi" (n cameras in layers, as in the
            multi-camera paper).
        count: Number of rig cameras (2 for stereo).
        baseline_mm: Distance between neighbouring optical centres in a layer [mm].
        layers: Rows of cameras (multi layout); cameras are split evenly over the layers.
        layer_spacing_mm: Vertical distance between layers [mm].
        layer_depth_mm: How much farther back each layer sits from the plant [mm].
        width: Image width [px].
        height: Image height [px].
        fovy_deg: Vertical field of view [deg]; 33.4 deg gives f = 800 px at 480 rows.
        position_m: Centre of the rig in the world frame [m].
        look_at_m: Point the rig looks at, in the world frame [m].
        converge: Aim every camera at `look_at_m` (toed in) instead of all along the rig's
            axis: the views then share the scene around that point, at the cost of rows
            that are no longer epipolar lines.
        clipper_camera: Add a camera on the clipper (not part of the stereo rig).
        shadows: Render shadows in perception images (realism; costs time on llvmpipe).
        msaa: Render with 4x multisampling (anti-aliased edges; 1.7x the render time of a
            camera on llvmpipe, scripts/bench_scene.py), off by default.
    """

    layout: Literal["stereo", "multi"] = "stereo"
    count: int = Field(2, ge=2, le=16)
    baseline_mm: float = Field(100.0, gt=0.0, le=2000.0)
    layers: int = Field(1, ge=1, le=4)
    layer_spacing_mm: float = Field(120.0, ge=0.0, le=2000.0)
    layer_depth_mm: float = Field(0.0, ge=0.0, le=2000.0)
    width: int = Field(640, ge=64, le=4096)
    height: int = Field(480, ge=48, le=4096)
    fovy_deg: float = Field(33.4, gt=5.0, lt=150.0)
    position_m: Vec3 = (-0.3, 0.0, 0.8)
    look_at_m: Vec3 = (0.62, 0.0, 0.75)
    converge: bool = False
    clipper_camera: bool = False
    shadows: bool = True
    msaa: bool = False

    @model_validator(mode="after")
    def _layout(self) -> CameraConfig:
        if self.layout == "stereo" and self.count != 2:
            raise ValueError(f"a stereo layout has exactly 2 cameras, got count = {self.count}")
        if self.layers > self.count:
            raise ValueError(f"layers ({self.layers}) cannot exceed count ({self.count})")
        delta = [a - b for a, b in zip(self.look_at_m, self.position_m, strict=True)]
        if sum(d * d for d in delta) < 1e-6:
            raise ValueError("look_at_m must differ from position_m")
        return self


class LightingConfig(_Section):
    """Lights: a sun-like directional key light plus ambient, varied per seed.

    Attributes:
        intensity: Diffuse intensity of the key light (1 = bright daylight).
        intensity_jitter: Relative random variation of the intensity per seed.
        azimuth_deg: Direction the light comes from, about z (0 = from behind the rig).
        elevation_deg: Elevation of the light above the horizon [deg].
        direction_jitter_deg: Random variation of azimuth and elevation per seed [deg].
        ambient: Ambient light level.
    """

    intensity: float = Field(0.75, ge=0.0, le=3.0)
    intensity_jitter: float = Field(0.15, ge=0.0, le=1.0)
    azimuth_deg: float = Field(20.0, ge=-360.0, le=360.0)
    elevation_deg: float = Field(55.0, gt=0.0, le=90.0)
    direction_jitter_deg: float = Field(15.0, ge=0.0, le=90.0)
    ambient: float = Field(0.3, ge=0.0, le=1.0)


class NoiseConfig(_Section):
    """The image-noise model applied to every rendered perception image.

    Attributes:
        sigma: Standard deviation of Gaussian sensor noise [grey levels, 0..255].
        blur_px: Standard deviation of a Gaussian blur (defocus, motion) [px]; 0 = none.
        exposure: Exposure gain (1 = as rendered, < 1 darker, > 1 brighter, clipped).
    """

    sigma: float = Field(2.0, ge=0.0, le=64.0)
    blur_px: float = Field(0.0, ge=0.0, le=20.0)
    exposure: float = Field(1.0, gt=0.0, le=8.0)


class EpisodeConfig(_Section):
    """Timing of one harvest episode.

    Attributes:
        time_limit_s: Simulated time after which the episode stops [s].
        settle_s: Simulated time the scene settles before the first images [s].
        physics_dt_s: Physics time step [s].
    """

    time_limit_s: float = Field(120.0, gt=0.0, le=3600.0)
    settle_s: float = Field(0.3, ge=0.0, le=10.0)
    physics_dt_s: float = Field(0.002, gt=0.0, le=0.01)


class ClipperConfig(_Section):
    """The clipper's hardware, where a design may differ from the shipped arm
    (assets/arm/arm.xml; the geometry of jaws and pads is the file's).

    Attributes:
        grip_force_n: The most each jaw squeezes with [N] (the drive's force limit: the
            mean half-gap's tendon carries twice this). A cut unit is held by the pads'
            friction alone, so this sets how hard a swing it survives.
        pad_friction: Sliding friction coefficient of the rubber pads (their torsional and
            rolling friction stay the file's).
    """

    grip_force_n: float = Field(8.0, gt=0.0, le=50.0)
    pad_friction: float = Field(1.2, gt=0.0, le=3.0)


class HarvesterConfig(_Section):
    """How the harvester goes about each unit: the strategy a harvester's designer tunes.

    Every default is the measured setting of `sim.strategy` (docs/harvest.md); None takes the
    crop's own.

    Attributes:
        approach_opening_mm: Half-gap the jaws approach the stem with [mm], at most the
            clipper's full half-gap (35 mm, assets/arm/arm.xml); None: fully open. Narrower
            jaws let fewer neighbouring stems in, but forgive less of the aim.
        max_attempts: Tries per unit: a unit still there after a missed cut is tried again,
            from another approach pitch and `retry_deeper_mm` deeper.
        retry_deeper_mm: How much deeper than the estimate a retry aims [mm].
        max_regrips: Regrips per attempt when the clipper's encoders say a close went wrong
            (shut on nothing, or stopped wider than a stem).
        probe_steps_mm: Shut on nothing: close again this much deeper (negative: nearer) [mm],
            one step per such close of an attempt, the last repeating; None: the crop's (rose
            15; litchi -15, then 45).
        depth_bias_mm: How much deeper than the seen unit the cut point is aimed (the stem or
            twig stands behind what the cameras see) [mm]; None: the crop's (rose 8.5,
            litchi 5).
        carry_acceleration_scale: Acceleration (and jerk) limits of the move to the bin as a
            fraction of the arm's: a unit held by friction alone swings out when the arm
            accelerates hard.
        vision: The localisation settings the harvester acts on: "harvest" keeps every match
            (a wasted attempt costs only time), "localize" the localisation defaults of
            `harvest localize` (fewer false targets, fewer units).
        vision_method: The matching method (epipolar, ncc, multi; fused needs 3+ cameras);
            None: the crop's measured default.
    """

    approach_opening_mm: float | None = Field(None, gt=0.0, le=35.0)
    max_attempts: int = Field(2, ge=1, le=10)
    retry_deeper_mm: float = Field(10.0, ge=0.0, le=100.0)
    max_regrips: int = Field(2, ge=0, le=10)
    probe_steps_mm: tuple[float, ...] | None = None
    depth_bias_mm: float | None = Field(None, ge=-50.0, le=100.0)
    carry_acceleration_scale: float = Field(0.5, gt=0.0, le=1.0)
    vision: Literal["harvest", "localize"] = "harvest"
    vision_method: Literal["epipolar", "ncc", "multi", "fused"] | None = None

    @model_validator(mode="after")
    def _probes(self) -> HarvesterConfig:
        steps = self.probe_steps_mm
        if steps is not None and (not steps or any(abs(x) > 100.0 for x in steps)):
            raise ValueError("probe_steps_mm must list 1 or more steps within +-100 mm")
        return self


class LightEvent(_Section):
    """At `time_s`, scale the key light's intensity (e.g. a cloud)."""

    kind: Literal["light"]
    time_s: float = Field(ge=0.0)
    intensity: float = Field(ge=0.0, le=3.0)


class CameraShiftEvent(_Section):
    """At `time_s`, knock one rig camera out of calibration (rig.json keeps the old pose)."""

    kind: Literal["camera_shift"]
    time_s: float = Field(ge=0.0)
    camera: int = Field(0, ge=0)
    translation_mm: Vec3 = (0.0, 0.0, 0.0)
    rotation_deg: Vec3 = (0.0, 0.0, 0.0)


Event = Annotated[LightEvent | CameraShiftEvent, Field(discriminator="kind")]


class Scenario(_Section):
    """A harvest scenario.

    Description: one plant in front of the arm, a camera rig on the harvester, lights and noise.
    Randomizations (per seed): plant structure, bloom placement, sizes and colours, leaves,
    light intensity and direction, sensor noise.
    Success conditions: a bloom is harvested when its stem was cut and it lies in the bin.
    """

    # The sections are frozen, so one shared default instance is safe.
    name: str = "custom"
    crop: Crop = "rose"
    description: str = ""
    plant: PlantConfig = PlantConfig()
    cameras: CameraConfig = CameraConfig()
    lighting: LightingConfig = LightingConfig()
    noise: NoiseConfig = NoiseConfig()
    episode: EpisodeConfig = EpisodeConfig()
    clipper: ClipperConfig = ClipperConfig()
    harvester: HarvesterConfig = HarvesterConfig()
    events: tuple[Event, ...] = ()

    @model_validator(mode="after")
    def _across_sections(self) -> Scenario:
        if self.harvester.vision_method == "fused" and self.cameras.count < 3:
            raise ValueError(
                f"harvester.vision_method 'fused' needs 3 or more cameras, the rig has "
                f"{self.cameras.count}"
            )
        for i, event in enumerate(self.events):
            if isinstance(event, CameraShiftEvent) and event.camera >= self.cameras.count:
                raise ValueError(
                    f"events[{i}].camera = {event.camera} but the rig has "
                    f"{self.cameras.count} cameras (0..{self.cameras.count - 1})"
                )
        return self

    def to_dict(self) -> dict[str, Any]:
        """The scenario as resolved (all defaults filled in), JSON-ready."""
        return self.model_dump(mode="json")


# Embedded defaults per crop: usable with no file at all. A litchi tree is taller and wider,
# its units are clusters of several fruit, and its fruit are smaller than a rose bloom.
_CROP_DEFAULTS: dict[str, dict[str, Any]] = {
    "rose": {"name": "rose_default", "crop": "rose"},
    "litchi": {
        "name": "litchi_default",
        "crop": "litchi",
        "plant": {
            "blooms": 6,
            "distance_m": 0.65,
            "bloom_height_m": [0.6, 1.05],
            "canopy_radius_m": 0.3,
            "leaves": 360,
            "bloom_radius_m": [0.014, 0.018],
            "min_spacing_m": 0.13,
        },
        "cameras": {"position_m": [-0.3, 0.0, 0.85], "look_at_m": [0.65, 0.0, 0.82]},
    },
}


def _format_error(exc: ValidationError, source: str) -> str:
    """One line naming every offending key, e.g. `cameras.baseline_mm: ...`."""
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"] if not str(p).startswith("function-after"))
        loc = loc.replace("LightEvent.", "").replace("CameraShiftEvent.", "")
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        parts.append(f"{loc}: {msg}" if loc else msg)
    return f"invalid scenario {source}: " + "; ".join(parts)


def _deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def scenario_from_dict(data: dict[str, Any], source: str = "<dict>") -> Scenario:
    """Validate a scenario mapping on top of its crop's embedded default."""
    crop = data.get("crop", "rose")
    if crop not in _CROP_DEFAULTS:
        choices = ", ".join(sorted(_CROP_DEFAULTS))
        raise ScenarioError(
            f"invalid scenario {source}: crop: must be one of {choices}, got {crop!r}"
        )
    merged = _deep_merge(_CROP_DEFAULTS[crop], data)
    try:
        return Scenario.model_validate(merged)
    except ValidationError as exc:
        raise ScenarioError(_format_error(exc, source)) from None


def default_scenario(crop: str = "rose") -> Scenario:
    """The embedded default scenario of a crop (no file needed)."""
    return scenario_from_dict({"crop": crop}, source=f"<default {crop}>")


def available_scenarios() -> list[str]:
    """Names of the scenario files shipped in scenarios/."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(spec: str | Path | None = None, crop: str | None = None) -> Scenario:
    """Load a scenario from a TOML path, a shipped scenario name, or the crop's default.

    Args:
        spec: A path to a TOML file, the name of a file in scenarios/ (without .toml), or None.
        crop: With no spec, the crop whose embedded default to use; with a spec, an override of
            the file's crop (it must agree with the file, if the file names one).
    """
    if spec is None:
        return default_scenario(crop or "rose")
    path = Path(spec)
    if not path.suffix and not path.exists():
        path = SCENARIO_DIR / f"{spec}.toml"
    if not path.is_file():
        names = ", ".join(available_scenarios()) or "none"
        raise ScenarioError(f"scenario {str(spec)!r} not found (a TOML path, or one of: {names})")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"invalid scenario {path}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read scenario {path}: {exc}") from None
    if crop is not None:
        if "crop" in data and data["crop"] != crop:
            raise ScenarioError(f"scenario {path} is for crop {data['crop']!r}, not {crop!r}")
        data["crop"] = crop
    data.setdefault("name", path.stem)
    return scenario_from_dict(data, source=str(path))
