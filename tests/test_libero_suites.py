"""LiberoGoal and LiberoLong: articulated fixtures drive predicates, multi-part goals, experts,
and building envs from LIBERO-dialect BDDL files."""

import gymnasium as gym
import numpy as np
import pytest

from flowvla_bench.envs.suites import bddl_file_suite, get_suite
from flowvla_bench.experts.scripted import ScriptedExpert
from flowvla_bench.sim.bddl import load_bddl
from flowvla_bench.sim.init_states import load_init_states
from flowvla_bench.sim.predicates import holds
from flowvla_bench.sim.scene import BDDLScene


def _scene_at(suite: str, task: int, state: int = 0) -> BDDLScene:
    s = get_suite(suite)
    scene = BDDLScene(load_bddl(s.task_files[task]))
    scene.reset()
    scene.sim.set_state_from_flattened(load_init_states(s.init_states_file(task), scene)[state])
    scene.sim.forward()
    return scene


def _run_expert(scene: BDDLScene, steps: int) -> bool:
    expert = ScriptedExpert(scene)
    for _ in range(steps):
        scene.step(expert.act())
        if scene._check_success():
            return True
    return False


MIN_VISIBLE_PIXELS = 20  # at 128², of each movable object of interest (the least is ~50)


@pytest.mark.parametrize("suite", ["libero_spatial", "libero_object", "libero_goal",
                                   "libero_long"])
def test_the_agent_view_sees_every_object_of_interest_at_reset(suite):
    """A fixture between the agent camera and an object leaves a policy blind to it (T09's
    microwave hid both mugs until 472686a)."""
    from flowvla_bench.sim.rendering import SceneRenderer

    hidden = []
    for task in range(len(get_suite(suite).task_files)):
        scene = _scene_at(suite, task)
        renderer = SceneRenderer(scene.mj_model, scene.mj_data, 128, 128)
        try:
            _, body = renderer.render_depth_and_bodies("agentview")
            owner = np.full(scene.mj_model.nbody, -3)
            owner[scene.mj_model.geom_bodyid] = scene.geom_owner
            seen = owner[np.maximum(body, 0)][body >= 0]
            hidden += [f"T{task:02d} {name}: {np.sum(seen == scene.owner_index(name))} px"
                       for name in scene.task.obj_of_interest
                       if not scene.entities[name].info.fixture
                       and np.sum(seen == scene.owner_index(name)) < MIN_VISIBLE_PIXELS]
        finally:
            renderer.close()
            scene.close()
    assert not hidden, hidden


def test_drawer_opened_by_the_expert_reads_open():
    scene = _scene_at("libero_goal", 0)  # open the middle drawer of the cabinet
    try:
        (goal,) = scene.task.goal
        close = goal.__class__("Close", goal.args, goal.line)
        assert holds(scene, close) and not holds(scene, goal)
        assert _run_expert(scene, 300)
        assert holds(scene, goal) and not holds(scene, close)
        assert scene.joint_qpos("wooden_cabinet_1", "middle_drawer") > 0.06
        assert scene.joint_qpos("wooden_cabinet_1", "top_drawer") < 0.01  # others stay shut
    finally:
        scene.close()


def test_drawer_closed_by_the_expert_reads_close_with_the_bowl_inside():
    scene = _scene_at("libero_long", 3)  # bowl in the bottom drawer, then close it
    try:
        placed, closed = scene.task.goal
        assert not holds(scene, closed) and not holds(scene, placed)
        assert _run_expert(scene, 520)
        assert holds(scene, closed) and holds(scene, placed)
    finally:
        scene.close()


def test_multi_part_goal_succeeds_only_when_every_part_holds():
    scene = _scene_at("libero_long", 2)  # turn on the stove and put the moka pot on it
    try:
        turn_on, on_stove = scene.task.goal
        cook = scene.region("flat_stove_1_cook_region")
        pot = scene.entity("moka_pot_1").model
        qpos = scene.mj_data.joint(pot.joints[0]).qpos
        start = qpos.copy()

        def settle():
            for _ in range(15):
                scene.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))

        scene.set_joint_qpos("flat_stove_1", "knob", 1.0)
        settle()
        assert holds(scene, turn_on) and not holds(scene, on_stove)
        assert not scene._check_success()
        qpos[:3] = cook.pos + [0, 0, -pot.bottom_offset[2] + 0.002]
        scene.set_joint_qpos("flat_stove_1", "knob", 0.0)
        settle()
        assert holds(scene, on_stove) and not holds(scene, turn_on)
        assert not scene._check_success()
        scene.set_joint_qpos("flat_stove_1", "knob", 1.0)
        settle()
        assert scene._check_success()
        qpos[:] = start
    finally:
        scene.close()


@pytest.mark.parametrize("suite,task", [("libero_goal", 7), ("libero_goal", 9),
                                        ("libero_long", 0), ("libero_long", 4)])
def test_expert_smoke(scripted_episodes, suite, task):
    results = scripted_episodes(suite, task, [0])
    assert all(r.success for r in results), results
    assert all(r.steps < get_suite(suite).max_episode_steps for r in results)


@pytest.mark.slow
@pytest.mark.parametrize("suite", ["libero_object", "libero_goal", "libero_long"])
def test_expert_smoke_every_task(scripted_episodes, suite):
    s = get_suite(suite)
    failed = [r for t in range(len(s.task_files)) for r in scripted_episodes(suite, t, [0, 1])
              if not r.success]
    assert not failed, failed


LIBERO_STYLE = """
(define (problem LIBERO_Kitchen_Tabletop_Manipulation)
  (:domain robosuite)
  (:language put the black bowl on the plate)
    (:regions
      (bowl_init_region (:target kitchen_table) (:ranges ((-0.21 -0.01 -0.19 0.01))))
      (plate_init_region (:target kitchen_table) (:ranges ((-0.01 0.19 0.01 0.21))))
      (cabinet_init_region (:target kitchen_table) (:ranges ((0.05 -0.3 0.05 -0.3)))
          (:yaw_rotation ((3.14159 3.14159))))
      (top_region (:target white_cabinet_1))
    )
  (:fixtures
    kitchen_table - kitchen_table
    white_cabinet_1 - white_cabinet
  )
  (:objects
    akita_black_bowl_1 - akita_black_bowl
    plate_1 - plate
    cookies_1 - {extra}
  )
  (:obj_of_interest akita_black_bowl_1 plate_1)
  (:init
    (On akita_black_bowl_1 kitchen_table_bowl_init_region)
    (On plate_1 kitchen_table_plate_init_region)
    (On cookies_1 kitchen_table_cabinet_init_region)
    (On white_cabinet_1 kitchen_table_cabinet_init_region)
    (Close white_cabinet_1_top_region)
  )
  (:goal (And (On akita_black_bowl_1 plate_1)))
)
"""


def test_from_bddl_builds_a_libero_dialect_file(tmp_path, monkeypatch):
    """A room table, LIBERO category names (white_cabinet, cookies) and cached init states."""
    monkeypatch.setenv("FLOWVLA_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "bowl_on_plate.bddl"
    path.write_text(LIBERO_STYLE.format(extra="cookies").replace(
        "    (On cookies_1 kitchen_table_cabinet_init_region)\n", "").replace(
        "    cookies_1 - cookies\n", ""))
    env = gym.make("FlowVLA/FromBDDL-v0", bddl_file=str(path), init_states=2,
                   obs_mode="proprio")
    try:
        obs, info = env.reset(seed=0, options={"init_state": 1})
        assert info["instruction"] == "put the black bowl on the plate"
        for _ in range(5):
            obs, _, terminated, _, info = env.step(np.zeros(7))
        assert not terminated and env.observation_space.contains(obs)
        assert env.spec.max_episode_steps == 600
    finally:
        env.close()
    assert len(list((tmp_path / "cache" / "init_states").glob("bowl_on_plate-*-2.npz"))) == 1
    # a call for more states never reads the 2-state file
    two, fifty = (bddl_file_suite(path, init_states=n).init_states_file(0) for n in (2, 50))
    assert two.exists() and fifty != two and not fifty.exists()
    # states made under another placement rule are never read as this one's
    with monkeypatch.context() as patch:
        patch.setattr("flowvla_bench.sim.scene.FIXED_YAW", (0.0, 0.0))
        assert bddl_file_suite(path, init_states=2).init_states_file(0) != two
    # a stale cache (made for another model) is remade, not an error with a fix for suites
    with np.load(two) as f:
        states = f["states"]
    np.savez_compressed(two, states=states, digest="an older model", seed=0)
    gym.make("FlowVLA/FromBDDL-v0", bddl_file=str(path), init_states=2,
             obs_mode="proprio").close()
    with np.load(two) as f:
        assert str(f["digest"]) != "an older model"
        np.testing.assert_array_equal(f["states"], states)


def test_from_bddl_unknown_category_names_it_and_the_known_ones(tmp_path):
    path = tmp_path / "unknown.bddl"
    path.write_text(LIBERO_STYLE.format(extra="flux_capacitor"))
    with pytest.raises(ValueError, match="unknown object category 'flux_capacitor'.*akita"):
        gym.make("FlowVLA/FromBDDL-v0", bddl_file=str(path))


def test_from_bddl_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        gym.make("FlowVLA/FromBDDL-v0", bddl_file=str(tmp_path / "nope.bddl"))


def test_a_layout_that_cannot_place_an_object_is_a_rejected_try_that_names_it(tmp_path):
    """robosuite's bare "Cannot place all objects" rejects that one candidate; when every try
    fails, the error names the file, the object, its region and the reasons."""
    from flowvla_bench.sim.bddl import load_bddl
    from flowvla_bench.sim.init_states import MAX_TRIES, generate_init_states
    from flowvla_bench.sim.scene import BDDLScene

    path = tmp_path / "crowded.bddl"  # the plate's region is the bowl's: no room for both
    path.write_text(LIBERO_STYLE.format(extra="cookies").replace(
        "(-0.01 0.19 0.01 0.21)", "(-0.21 -0.01 -0.19 0.01)").replace(
        "    (On cookies_1 kitchen_table_cabinet_init_region)\n", "").replace(
        "    cookies_1 - cookies\n", ""))
    scene = BDDLScene(load_bddl(path))
    try:
        with pytest.raises(RuntimeError) as err:
            generate_init_states(scene, 1, seed=0)
    finally:
        scene.close()
    assert str(path) in str(err.value)
    assert f"no valid state 0 in {MAX_TRIES} tries (rejected: {MAX_TRIES}x" in str(err.value)
    assert "no free spot for plate_1 (On main_table_plate_init_region) clear of " \
        "['akita_black_bowl_1']" in str(err.value)
