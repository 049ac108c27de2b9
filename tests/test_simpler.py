"""Simpler-style tasks: the episode grid, SimplerEnv's success rule, the grasp flag, no
termination on success, the gym ids, and the scripted expert."""

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from flowvla_bench.envs.suites import get_suite
from flowvla_bench.envs.task_env import TaskSuiteEnv
from flowvla_bench.experts.scripted import ScriptedExpert
from flowvla_bench.sim.bddl import parse_bddl
from flowvla_bench.sim.episode_grid import (
    JITTER_XY,
    grid_episodes,
    jittered_grid_states,
    scene_episodes,
)
from flowvla_bench.sim.episode_metrics import EpisodeMetrics, source_object, touches_only
from flowvla_bench.sim.init_states import HOLD
from flowvla_bench.sim.predicates import goal_satisfied
from flowvla_bench.sim.scene import TABLE_TOP

SIMPLER = {  # suite: (gym id, instruction, step limit)
    "simpler_spoon_on_towel": ("FlowVLA/SimplerSpoonOnTowel-v0", "put the spoon on the towel",
                               240),
    "simpler_carrot_on_plate": ("FlowVLA/SimplerCarrotOnPlate-v0", "put carrot on plate", 240),
    "simpler_stack_block": ("FlowVLA/SimplerStackBlock-v0",
                            "stack the green block on the yellow block", 240),
    "simpler_eggplant_in_basket": ("FlowVLA/SimplerEggplantInBasket-v0",
                                   "put eggplant into yellow basket", 320),
}


@pytest.fixture(scope="module")
def envs():
    made = {name: TaskSuiteEnv(suite=name, task=0, obs_mode="proprio") for name in SIMPLER}
    yield made
    for env in made.values():
        env.close()


def put(scene, obj, xy, z, yaw=0.0):
    """Set an object's pose (xy relative to the table centre, z in the world) at rest."""
    joint = scene.entity(obj).model.joints[0]
    pose = [xy[0] + TABLE_TOP[0], xy[1] + TABLE_TOP[1], z, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    scene.sim.data.set_joint_qpos(joint, np.array(pose, dtype=float))
    scene.sim.data.set_joint_qvel(joint, np.zeros(6))


def settle(scene, steps=25):
    for _ in range(steps):
        scene.step(HOLD)


def fresh(env, state=0):
    env.reset(options={"init_state": state})
    return env.scene


def rest_z(scene, obj, below: float) -> float:
    """World z of ``obj``'s centre resting on a surface at height ``below``, plus 5 mm."""
    return below - scene.entity(obj).model.bottom_offset[2] + 0.005


# ------------------------------------------------------------------ suites, ids, grid
@pytest.mark.parametrize("name", SIMPLER)
def test_id_registered_with_instruction_step_limit_and_passes_check_env(name):
    env_id, instruction, steps = SIMPLER[name]
    suite = get_suite(name)
    assert suite.init_states_per_task == 24 and suite.success_at_final_step
    assert gym.spec(env_id).max_episode_steps == steps == suite.max_episode_steps
    env = gym.make(env_id, camera_size=64)
    try:
        _, info = env.reset(seed=3)
        assert info["instruction"] == instruction
        assert 0 <= info["init_state"] < 24 and info["grasp"] is False
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("name", SIMPLER)
def test_grid_has_24_distinct_non_overlapping_episodes(envs, name):
    scene = envs[name].scene
    episodes = scene_episodes(scene)
    assert len(episodes) == 24
    assert len({tuple((p.obj, p.xy, p.yaw) for p in e) for e in episodes}) == 24, "duplicates"
    radius = {n: e.model.horizontal_radius for n, e in scene.entities.items()}
    for a, b in (e for e in episodes):
        gap = np.hypot(a.xy[0] - b.xy[0], a.xy[1] - b.xy[1])
        assert gap >= radius[a.obj] + radius[b.obj], f"footprints overlap in {a, b}"


@pytest.mark.parametrize("name", SIMPLER)
def test_stored_states_put_objects_at_their_grid_points(envs, name):
    env = envs[name]
    for i, episode in enumerate(scene_episodes(env.scene)):
        scene = fresh(env, i)
        for p in episode:
            xy = scene.body_pos(p.obj)[:2] - TABLE_TOP[:2]
            assert np.linalg.norm(xy - p.xy) < 0.01, f"state {i}: {p.obj} at {xy}, grid {p.xy}"
            x_axis = scene.body_mat(p.obj)[:, 0]
            dyaw = np.angle(np.exp(1j * (np.arctan2(x_axis[1], x_axis[0]) - p.yaw)))
            assert abs(dyaw) < 0.05, f"state {i}: {p.obj} yaw off by {dyaw:.3f} rad"


@pytest.mark.parametrize("name", ["simpler_carrot_on_plate", "simpler_stack_block"])
def test_training_states_are_near_the_grid_never_on_it_and_seeded(envs, name):
    env = envs[name]
    scene = env.scene
    states, _ = jittered_grid_states(scene, 3, seed=7)
    again, _ = jittered_grid_states(scene, 3, seed=7)
    assert np.array_equal(states, again), "the same seed gives the same states"
    assert not np.array_equal(states, jittered_grid_states(scene, 3, seed=8)[0])
    movable = [n for n, e in scene.entities.items() if not e.info.fixture]
    grid = [{p.obj: np.array(p.xy) for p in e} for e in scene_episodes(scene)]
    for state in states:
        env.reset(options={"init_state": 0})
        scene.sim.set_state_from_flattened(state)
        scene.sim.forward()
        xy = {n: scene.body_pos(n)[:2] - TABLE_TOP[:2] for n in movable}
        nearest = min(grid, key=lambda g: sum(np.linalg.norm(xy[n] - g[n]) for n in movable))
        off = [np.linalg.norm(xy[n] - nearest[n]) for n in movable]
        assert max(off) < np.sqrt(2) * JITTER_XY + 0.01, f"too far from the grid: {off}"
        assert max(off) > 1e-3, "a training state sits on an evaluation state"

GRID_TASK = """(define (problem grid) (:domain robosuite) (:language put a on b)
  (:regions (pa (:target main_table) (:ranges ((0 0 0 0) (0.3 0 0.3 0)))
                (:yaw_rotation ((0 0) (1 1) (2 2))))
            (pb (:target main_table) (:ranges ((0 0 0 0) (0.3 0 0.3 0))))
            (near (:target b_1)))
  (:fixtures main_table - table) (:objects a_1 - carrot b_1 - plate)
  (:init (On a_1 main_table_pa) (On b_1 {b_region}))
  (:goal (On a_1 b_1)))"""


def test_grid_skips_overlaps_and_orders_first_object_outermost():
    task = parse_bddl(GRID_TASK.format(b_region="main_table_pb"))
    episodes = grid_episodes(task, {"a_1": 0.1, "b_1": 0.1})
    # 2 points x 3 yaws for a, 2 points for b, less the 6 with both at one point
    assert [(a.xy, a.yaw, b.xy) for a, b in episodes] == [
        ((0.0, 0.0), 0.0, (0.3, 0.0)), ((0.0, 0.0), 1.0, (0.3, 0.0)),
        ((0.0, 0.0), 2.0, (0.3, 0.0)), ((0.3, 0.0), 0.0, (0.0, 0.0)),
        ((0.3, 0.0), 1.0, (0.0, 0.0)), ((0.3, 0.0), 2.0, (0.0, 0.0))]
    assert len(grid_episodes(task, {"a_1": 0.2, "b_1": 0.2})) == 0  # 0.3 m is too close


def test_grid_object_off_a_table_region_is_a_clear_error():
    task = parse_bddl(GRID_TASK.format(b_region="b_1_near"))
    with pytest.raises(ValueError, match="b_1 must be placed On a table region with :ranges"):
        grid_episodes(task, {"a_1": 0.1, "b_1": 0.1})


# ------------------------------------------------------------------ success rule
def test_carrot_resting_on_plate_succeeds_and_beside_it_fails(envs):
    env = envs["simpler_carrot_on_plate"]
    scene = fresh(env)
    plate = scene.body_pos("plate_1") - TABLE_TOP
    put(scene, "carrot_1", plate[:2], rest_z(scene, "carrot_1", scene.table_top_z + 0.014))
    settle(scene)
    assert scene.in_contact("carrot_1", "plate_1") and env.metrics.success()
    put(scene, "carrot_1", plate[:2] + [0.0, 0.16], rest_z(scene, "carrot_1", scene.table_top_z))
    settle(scene)
    assert not env.metrics.success(), "a carrot on the table beside the plate is not on it"
    put(scene, "carrot_1", plate[:2], scene.table_top_z + 0.12)
    scene.sim.forward()
    assert not env.metrics.success(), "a carrot 10 cm above the plate is not on it"


def test_carrot_over_the_plate_edge_touching_the_table_fails_the_contact_rule(envs):
    env = envs["simpler_carrot_on_plate"]
    scene = fresh(env)
    plate = scene.body_pos("plate_1") - TABLE_TOP
    # long axis (local y) radial; the centre just past the rim, so the tip rests on the table
    put(scene, "carrot_1", plate[:2] + [0.0, 0.095], rest_z(scene, "carrot_1",
                                                              scene.table_top_z + 0.014))
    settle(scene, 40)
    metrics = env.metrics
    assert scene.in_contact("carrot_1", "plate_1"), "setup: the carrot should lean on the plate"
    assert scene.in_contact("carrot_1", "main_table"), "setup: its tip should touch the table"
    assert not metrics.success(), "touching the table as well as the plate is not success"


def test_spoon_is_exempt_from_the_contact_rule(envs):
    env = envs["simpler_spoon_on_towel"]
    scene = fresh(env)
    towel = scene.body_pos("towel_1") - TABLE_TOP
    # spoon centre 1 cm inside the towel's +y edge, bowl hanging off onto the table
    put(scene, "spoon_1", towel[:2] + [0.0, 0.055], rest_z(scene, "spoon_1",
                                                           scene.table_top_z + 0.006))
    settle(scene, 40)
    assert scene.in_contact("spoon_1", "main_table") and scene.in_contact("spoon_1", "towel_1")
    assert not touches_only(scene, "spoon_1", "towel_1", env.metrics.robot)
    assert env.metrics.success(), "the spoon may touch the table and still be on the towel"
    strict = EpisodeMetrics(scene, simpler_rule=True, contact_exempt=())
    assert not strict.success(), "without the exemption the same pose fails"


def test_stacked_block_succeeds_and_side_by_side_fails(envs):
    env = envs["simpler_stack_block"]
    scene = fresh(env)
    yellow = scene.body_pos("yellow_block_1")
    put(scene, "green_block_1", yellow[:2] - TABLE_TOP[:2], rest_z(scene, "green_block_1",
                                                                  yellow[2] + 0.025))
    settle(scene)
    assert env.metrics.success()
    put(scene, "green_block_1", yellow[:2] - TABLE_TOP[:2] + [0, 0.06],
        rest_z(scene, "green_block_1", scene.table_top_z))
    settle(scene)
    assert not env.metrics.success(), "blocks side by side are not stacked"


def test_eggplant_on_basket_floor_succeeds_and_on_table_fails(envs):
    env = envs["simpler_eggplant_in_basket"]
    scene = fresh(env)
    floor = scene.region("yellow_basket_1_contain_region").pos
    put(scene, "eggplant_1", floor[:2] - TABLE_TOP[:2], rest_z(scene, "eggplant_1", floor[2]),
        yaw=np.pi / 2)
    settle(scene)
    assert env.metrics.success()
    mirrored = (floor[0] - TABLE_TOP[0], TABLE_TOP[1] - floor[1])  # the basket's other side
    put(scene, "eggplant_1", mirrored, rest_z(scene, "eggplant_1", scene.table_top_z))
    settle(scene)
    assert scene.in_contact("eggplant_1", "main_table"), "setup: the eggplant is on the table"
    assert not env.metrics.success(), "an eggplant on the table is not in the basket"


# ------------------------------------------------------------------ source object and grasp
def test_source_object_is_the_first_movable_goal_argument(drawer_scene):
    assert source_object(drawer_scene) == "akita_black_bowl_1"
    task = SimpleNamespace(goal=(SimpleNamespace(args=("wooden_cabinet_1_top_region",)),),
                           obj_of_interest=("wooden_cabinet_1",))
    fake = SimpleNamespace(task=task, entities=drawer_scene.entities)
    assert source_object(fake) is None, "an Open goal on a fixture has no source object"


def test_libero_metrics_use_the_goal_predicates_and_track_the_source_object(drawer_scene):
    metrics = EpisodeMetrics(drawer_scene)
    assert metrics.source == "akita_black_bowl_1"
    metrics.update()
    assert not metrics.grasped, "nothing holds the bowl"
    assert metrics.success() == goal_satisfied(drawer_scene)


# one of the slowest episodes of each task (the gripper turns 90 degrees before the grasp)
@pytest.mark.parametrize("name,states", [("simpler_spoon_on_towel", (13,)),
                                         ("simpler_carrot_on_plate", (13,)),
                                         ("simpler_stack_block", (13,)),
                                         ("simpler_eggplant_in_basket", (12,))])
def test_expert_succeeds_at_final_step_without_termination_and_grasp_sticks(envs, name, states):
    env = envs[name]
    for state in states:
        env.reset(options={"init_state": state})
        expert = ScriptedExpert(env.scene)
        successes = []
        for _ in range(env.suite.max_episode_steps):
            _, reward, terminated, truncated, info = env.step(expert.act())
            assert not terminated, "Simpler episodes must not terminate on success"
            successes.append(info["success"])
        assert info["success"] and reward == 1.0, f"state {state}: not on target at the end"
        assert info["grasp"], f"state {state}: the source object was never grasped"
        assert not env.scene.is_grasped(env.metrics.source), "released at the end, yet grasp"
        settled = len(successes) - successes[::-1].index(False)
        assert settled < env.suite.max_episode_steps, f"state {state}: success came too late"


def test_grid_count_other_than_the_suites_is_a_clear_error(envs):
    from flowvla_bench.sim.episode_grid import generate_grid_states

    with pytest.raises(ValueError, match="the grid gives 24 episodes, the suite expects 50"):
        generate_grid_states(envs["simpler_stack_block"].scene, expected=50)


def test_expert_cli_caps_trials_at_the_suites_episode_count(capsys):
    from flowvla_bench.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["expert", "--suite", "simpler_stack_block", "--trials", "25"])
    assert exit_info.value.code == 2
    assert "at most 24: simpler_stack_block has 24 fixed initial states), got 25" in \
        capsys.readouterr().err
