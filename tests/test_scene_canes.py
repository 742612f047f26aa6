"""Flexible rose canes (`PlantConfig.cane_stiffness_nm_per_rad`): a cane bends about its root
on a spring, the shrub as generated is at rest, and the damage count sees the canes."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sim.cutting import Cutter
from sim.errors import ScenarioError
from sim.plants.rose import build_rose
from sim.scenario import default_scenario, scenario_from_dict
from sim.scene import build_scene
from sim.seeding import streams
from sim.snapshot import settle

STIFF = 5.0  # N m/rad: about a real cane's, the softest of the measured settings


def _flexible(stiffness: float = STIFF, crop: str = "rose"):
    return scenario_from_dict(
        {"crop": crop, "plant": {"cane_stiffness_nm_per_rad": stiffness}}, "<test>"
    )


def test_every_plant_geom_belongs_to_a_cane_or_the_crown() -> None:
    cfg = default_scenario("rose").plant
    plant = build_rose(cfg, streams(4)["plant"])
    parts = {g.part for g in plant.geoms}
    assert parts <= set(range(len(plant.canes) + 1))
    assert len(parts - {0}) == len(plant.canes) >= 5  # every cane holds geoms
    # a bloom is welded to the cane its stem joins: its stem geoms are on that part
    for b in plant.blooms:
        assert 0 <= b.part <= len(plant.canes)


def test_rigid_by_default_and_flexible_when_asked() -> None:
    rigid = build_scene(default_scenario("rose"), 2).compile()
    assert not any(rigid.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL for j in range(rigid.njnt))
    scene = build_scene(_flexible(), 2)
    model = scene.compile()
    balls = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL]
    assert len(balls) == len(scene.plant.canes)
    assert np.allclose(model.jnt_stiffness[balls], STIFF)
    # the welds hold each bloom to the body of the cane its stem joins
    for bloom, weld in zip(scene.plant.blooms, scene.welds, strict=True):
        body1 = model.body(int(model.equality(weld).obj1id[0])).name
        assert body1 == ("plant" if bloom.part == 0 else f"cane_{bloom.part}")
    # a litchi tree stays fixed
    litchi = build_scene(_flexible(crop="litchi"), 2).compile()
    assert not any(litchi.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL for j in range(litchi.njnt))


def test_the_shrub_as_generated_is_at_rest_and_a_pushed_cane_springs_back() -> None:
    scene = build_scene(_flexible(), 2)
    model = scene.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    built = np.array([data.body(b).xpos.copy() for b in scene.bloom_bodies])
    settle(model, data, 0.5)
    rest = np.array([data.body(b).xpos.copy() for b in scene.bloom_bodies])
    # the blooms' weight is balanced by the springs (unbalanced, they sag up to ~40 mm here)
    assert np.linalg.norm(rest - built, axis=1).max() < 5e-4
    # push the cane that holds a bloom sideways (1 N at its centre of mass), then let go
    i = next(k for k, b in enumerate(scene.plant.blooms) if b.part > 0)
    cane = model.body(f"cane_{scene.plant.blooms[i].part}").id
    data.xfrc_applied[cane, 1] = 1.0
    settle(model, data, 0.5)
    pushed = data.body(scene.bloom_bodies[i]).xpos.copy()
    assert np.linalg.norm(pushed - rest[i]) > 0.01
    data.xfrc_applied[cane] = 0.0
    settle(model, data, 1.5)
    back = data.body(scene.bloom_bodies[i]).xpos.copy()
    assert np.linalg.norm(back - rest[i]) < 1e-3


def test_cutting_a_bloom_unloads_its_cane() -> None:
    scene = build_scene(_flexible(), 2)
    model = scene.compile()
    data = mujoco.MjData(model)
    settle(model, data, 0.3)
    i = next(k for k, b in enumerate(scene.plant.blooms) if b.part > 0)
    cane = model.body(f"cane_{scene.plant.blooms[i].part}").id
    q0 = data.xquat[cane].copy()
    data.eq_active[model.equality(scene.welds[i]).id] = False
    settle(model, data, 1.0)
    # the spring that carried the bloom's weight now turns the cane up a little
    turned = 2.0 * np.arccos(min(1.0, abs(float(np.dot(q0, data.xquat[cane])))))
    assert 1e-3 < turned < 0.2


def test_damage_counts_the_canes() -> None:
    scene = build_scene(_flexible(), 2)
    model = scene.compile()
    cutter = Cutter(model, scene)
    for k in range(1, len(scene.plant.canes) + 1):
        geoms = np.flatnonzero(model.geom_bodyid == model.body(f"cane_{k}").id)
        assert geoms.size and cutter.plant_geom[geoms].all()


@pytest.mark.parametrize("bad", [-1.0, 1e5])
def test_a_cane_stiffness_out_of_range_is_refused(bad: float) -> None:
    with pytest.raises(ScenarioError, match="cane_stiffness_nm_per_rad"):
        _flexible(bad)
