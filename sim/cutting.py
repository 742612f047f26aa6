"""The physical cut and the damage count, read from MuJoCo's contacts.

A stem is cut (its weld released) only when both rubber pads of the clipper touch that unit's
own stem stub near its cut point and the jaws have closed past a threshold: closing on air, on
a leaf or on the plant's stem below the stub cuts nothing. Nothing here acts on the controller:
it is the simulator's model of what the blade does.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from sim.scene import ARM_PREFIX, LEAF_BIT, Scene

PADS = (f"{ARM_PREFIX}pad_left", f"{ARM_PREFIX}pad_right")
JAW_JOINTS = (f"{ARM_PREFIX}jaw_left", f"{ARM_PREFIX}jaw_right")
# Contacts on the stub farther than this from its cut point do not cut it [m].
CUT_TOLERANCE_M = 0.03
# The jaws have closed on a stem when the gap between the pads is at most its diameter plus
# twice this [m].
CLOSED_MARGIN_M = 0.0025
# A grip on the rounded end of a stub would squeeze it out of the jaws: contacts must lie at
# least this far inside the stub's ends [m].
END_MARGIN_M = 0.006
# The pads' half-length along the approach and half-height (arm.xml: 0.022 x 0.011 m): a stem
# is between the jaws when it crosses the pads' rectangle around the cut point [m].
PAD_HALF_LENGTH_M = 0.022
PAD_HALF_HEIGHT_M = 0.011
THROAT_M = 0.01
# Pad faces sit this far inside the jaw's slide origin (arm.xml: pad at y = 0.004, 3 mm thick).
PAD_FACE_OFFSET_M = 0.001


@dataclass
class ContactLog:
    """Plant parts the arm touched (distinct geoms), for the damage figure."""

    leaves: set[int] = field(default_factory=set)
    stems: set[int] = field(default_factory=set)
    other_blooms: set[int] = field(default_factory=set)

    def counts(self) -> dict[str, int]:
        """Distinct plant geoms touched by the arm, by kind."""
        return {
            "leaves_touched": len(self.leaves),
            "stems_touched": len(self.stems),
            "other_blooms_touched": len(self.other_blooms),
        }


class Cutter:
    """Geom ids and rules of cutting for one compiled scene."""

    def __init__(self, model: mujoco.MjModel, scene: Scene) -> None:
        self.pads = frozenset(model.geom(n).id for n in PADS)
        self.cut_point = model.site(f"{ARM_PREFIX}cut_point").id
        self.jaw_qpos = np.array([model.jnt_qposadr[model.joint(j).id] for j in JAW_JOINTS])
        arm_bodies = [b for b in range(model.nbody) if model.body(b).name.startswith(ARM_PREFIX)]
        self.arm_geom = np.isin(model.geom_bodyid, arm_bodies)
        # the plant body and the canes it holds (`sim.scene._add_plant`)
        plant = model.body("plant").id
        self.plant_geom = model.body_rootid[model.geom_bodyid] == plant
        self.leaf_geom = self.plant_geom & (model.geom_contype == LEAF_BIT)
        self.bloom_of_geom = np.full(model.ngeom, -1)
        self.stub_of_geom = np.full(model.ngeom, -1)
        self.stem_radius = np.zeros(len(scene.bloom_bodies))
        self.stub_half_length = np.zeros(model.ngeom)
        self.cut_site = np.zeros(len(scene.bloom_bodies), dtype=int)
        self.weld = np.zeros(len(scene.bloom_bodies), dtype=int)
        for i, (body, weld) in enumerate(zip(scene.bloom_bodies, scene.welds, strict=True)):
            gids = np.flatnonzero(model.geom_bodyid == model.body(body).id)
            self.bloom_of_geom[gids] = i
            stub = [g for g in gids if "_peduncle_" in model.geom(g).name]
            self.stub_of_geom[stub] = i
            self.stem_radius[i] = float(model.geom_size[stub[0], 0])
            self.stub_half_length[stub] = model.geom_size[stub, 1]
            self.cut_site[i] = model.site(f"{body}_cut").id
            self.weld[i] = model.equality(weld).id

    def _contacts(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(arm geom, other geom, position) of every contact that involves the arm."""
        n = data.ncon
        if n == 0:
            return np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3))
        g = data.contact.geom[:n]
        pos = data.contact.pos[:n]
        a1, a2 = self.arm_geom[g[:, 0]], self.arm_geom[g[:, 1]]
        keep = a1 ^ a2
        arm = np.where(a1, g[:, 0], g[:, 1])[keep]
        other = np.where(a1, g[:, 1], g[:, 0])[keep]
        return arm, other, pos[keep]

    def _stub_in_clipper(self, data: mujoco.MjData, stub: int) -> tuple[np.ndarray, np.ndarray]:
        """The stub's point nearest the cut point and its axis, in the clipper's frame.

        x runs along the approach, y across the jaws, z up.
        """
        R = data.site_xmat[self.cut_point].reshape(3, 3)
        c = data.site_xpos[self.cut_point]
        axis = data.geom_xmat[stub].reshape(3, 3)[:, 2]
        h = float(self.stub_half_length[stub])
        p0 = data.geom_xpos[stub]
        t = float(np.clip(np.dot(c - p0, axis), -h, h))
        return R.T @ (p0 + t * axis - c), R.T @ axis

    @staticmethod
    def _between_jaws(local: np.ndarray) -> bool:
        """Whether the stub crosses the pads' rectangle (not just touches their tips)."""
        # Behind the pads the jaws' throat narrows to the palm: a stem pushed in there is still
        # held across the pads' rear ends; in front of them it only touches their tips.
        inside = -PAD_HALF_LENGTH_M - THROAT_M <= local[0] <= PAD_HALF_LENGTH_M
        return bool(inside and abs(local[2]) <= PAD_HALF_HEIGHT_M + 0.01)

    @staticmethod
    def _closed_gap(a: np.ndarray, radius: float) -> float:
        """The pad gap [m] at which the jaws count as closed on a stub of axis `a` (clipper frame).

        A stem tilted across the jaws (in the plane of the closing direction) touches the pads'
        upper and lower edges, which hold apart by more than its diameter:
        2 r / cos(t) + pad height x tan(t), t its tilt from the pads' plane.
        """
        cos_t = float(np.sqrt(a[0] ** 2 + a[2] ** 2))
        tan_t = abs(float(a[1])) / max(cos_t, 1e-6)
        held = 2.0 * radius / max(cos_t, 1e-6) + 2.0 * PAD_HALF_HEIGHT_M * tan_t
        return held + 2.0 * CLOSED_MARGIN_M

    def step(self, data: mujoco.MjData, target: int | None, log: ContactLog) -> list[int]:
        """Record damage contacts and cut every stem the jaws have closed on; return the cut ones.

        Args:
            data: The current state (after mj_step).
            target: The bloom being harvested (its contacts are not damage), or None.
            log: Where damage contacts are recorded.
        """
        arm, other, pos = self._contacts(data)
        if arm.size == 0:
            return []
        bloom = self.bloom_of_geom[other]
        log.leaves.update(other[self.leaf_geom[other]].tolist())
        log.stems.update(other[self.plant_geom[other] & ~self.leaf_geom[other]].tolist())
        log.other_blooms.update(other[(bloom >= 0) & (bloom != target)].tolist())
        cut: list[int] = []
        stub = self.stub_of_geom[other]
        gap = float(data.qpos[self.jaw_qpos].sum()) + 2.0 * PAD_FACE_OFFSET_M
        for i in np.unique(stub[stub >= 0]):
            if not data.eq_active[self.weld[i]]:
                continue
            on = stub == i
            near = np.linalg.norm(pos[on] - data.site_xpos[self.cut_site[i]], axis=1)
            g = other[on]
            axis = data.geom_xmat[g].reshape(-1, 3, 3)[:, :, 2]  # capsule axes
            along = np.abs(np.einsum("ij,ij->i", pos[on] - data.geom_xpos[g], axis))
            inside = along <= self.stub_half_length[g] - END_MARGIN_M
            pads = set(arm[on][(near <= CUT_TOLERANCE_M) & inside].tolist())
            if not pads >= self.pads:
                continue
            local, axis_c = self._stub_in_clipper(data, int(g[0]))
            closed = gap <= self._closed_gap(axis_c, float(self.stem_radius[i]))
            if closed and self._between_jaws(local):
                data.eq_active[self.weld[i]] = False
                cut.append(int(i))
        return cut
