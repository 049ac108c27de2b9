"""Predicates against hand-built sim states: each has a case that holds and one that fails."""

import mujoco
import numpy as np
import pytest

from flowvla_bench.sim.bddl import Fact
from flowvla_bench.sim.init_states import load_init_states
from flowvla_bench.sim.predicates import holds


def _fact(pred, *args):
    return Fact(pred, tuple(args), 0)


def _put(scene, name, xyz, settle=30):
    """Teleport an object (upright) and let it settle with the robot holding still."""
    joint = scene.entity(name).model.joints[0]
    scene.sim.data.set_joint_qpos(joint, np.array([*xyz, 1, 0, 0, 0]))
    scene.sim.data.set_joint_qvel(joint, np.zeros(6))
    mujoco.mj_forward(scene.mj_model, scene.mj_data)
    for _ in range(settle):
        scene.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))


@pytest.fixture
def scene(drawer_scene, spatial, drawer_index):
    """The drawer task at its fixed initial state 0."""
    drawer_scene.reset()
    drawer_scene.sim.set_state_from_flattened(
        load_init_states(spatial.init_states_file(drawer_index), drawer_scene)[0])
    drawer_scene.sim.forward()
    return drawer_scene


def test_on_holds_for_bowl_resting_on_plate_and_not_beside_it(scene):
    plate = scene.body_pos("plate_1")
    _put(scene, "akita_black_bowl_1", plate + [0, 0, 0.04])
    assert holds(scene, _fact("On", "akita_black_bowl_1", "plate_1")), "bowl dropped on plate"
    _put(scene, "akita_black_bowl_1", plate + [0, -0.16, 0.03])
    assert not holds(scene, _fact("On", "akita_black_bowl_1", "plate_1")), "bowl beside plate"


def test_on_fails_when_bowl_hovers_above_plate(scene):
    plate = scene.body_pos("plate_1")
    _put(scene, "akita_black_bowl_1", plate + [0, 0, 0.04], settle=0)
    assert not holds(scene, _fact("On", "akita_black_bowl_1", "plate_1")), "no contact yet"


def test_on_region_uses_site_box_and_contact(scene):
    stove = scene.region("flat_stove_1_cook_region").pos
    _put(scene, "akita_black_bowl_2", stove + [0, 0, 0.03])
    assert holds(scene, _fact("On", "akita_black_bowl_2", "flat_stove_1_cook_region"))
    _put(scene, "akita_black_bowl_2", stove + [0.2, 0.25, 0.0])
    assert not holds(scene, _fact("On", "akita_black_bowl_2", "flat_stove_1_cook_region"))


def test_in_drawer_region_needs_containment(scene):
    fact = _fact("In", "akita_black_bowl_1", "wooden_cabinet_1_top_region")
    assert holds(scene, fact), "the init state puts bowl 1 in the open top drawer"
    _put(scene, "akita_black_bowl_1", scene.body_pos("plate_1") + [0, 0, 0.04])
    assert not holds(scene, fact)


def test_open_and_close_follow_drawer_joint(scene):
    top = "wooden_cabinet_1_top_region"
    assert holds(scene, _fact("Open", top)) and not holds(scene, _fact("Close", top))
    scene.set_joint_qpos("wooden_cabinet_1", "top_drawer", 0.0)
    mujoco.mj_forward(scene.mj_model, scene.mj_data)
    assert holds(scene, _fact("Close", top)) and not holds(scene, _fact("Open", top))
    assert holds(scene, _fact("Close", "wooden_cabinet_1_middle_region"))


def test_turn_on_and_off_follow_stove_knob(scene):
    assert holds(scene, _fact("TurnOff", "flat_stove_1"))
    scene.set_joint_qpos("flat_stove_1", "knob", 1.2)
    mujoco.mj_forward(scene.mj_model, scene.mj_data)
    assert holds(scene, _fact("TurnOn", "flat_stove_1"))
    assert not holds(scene, _fact("TurnOff", "flat_stove_1"))


def test_up_means_lifted_above_table(scene):
    assert not holds(scene, _fact("Up", "plate_1"))
    _put(scene, "plate_1", scene.body_pos("plate_1") + [0, 0, 0.3], settle=0)
    assert holds(scene, _fact("Up", "plate_1"))


def test_goal_success_is_conjunction(scene):
    plate = scene.body_pos("plate_1")
    _put(scene, "akita_black_bowl_1", plate + [0, 0, 0.04])
    assert scene._check_success()
