"""Expert smoke test: the scripted expert solves a few init states of every task."""

import numpy as np
import pytest

from flowvla_bench.experts.scripted import FINGERS_STILL, RAMP_STEPS, ScriptedExpert
from flowvla_bench.sim.bddl import Fact
from flowvla_bench.sim.init_states import load_init_states


@pytest.mark.parametrize("index", range(10))
def test_expert_solves_first_states(scripted_episodes, index):
    results = scripted_episodes("libero_spatial", index, [0, 1])
    failed = [r for r in results if not r.success]
    assert not failed, f"expert failed: {failed}"
    assert all(r.steps < 220 for r in results)


@pytest.mark.parametrize("obj", ["cookie_box_1", "ramekin_1", "akita_black_bowl_2", "plate_1"])
def test_every_object_is_graspable(drawer_scene, spatial, drawer_index, obj):
    """The expert lifts each object clear of its support and sets it down at the table centre."""
    scene = drawer_scene
    scene.reset()
    scene.sim.set_state_from_flattened(
        load_init_states(spatial.init_states_file(drawer_index), scene)[0])
    scene.sim.forward()
    start = scene.body_pos(obj)
    expert = ScriptedExpert(scene, goal=[Fact("On", (obj, "main_table_table_center"), 0)])
    highest = start[2]
    for _ in range(220):
        scene.step(expert.act())
        highest = max(highest, scene.body_pos(obj)[2])
    assert highest - start[2] > 0.03, f"{obj} was never lifted"
    centre = scene.region("main_table_table_center").pos
    assert np.linalg.norm(scene.body_pos(obj)[:2] - centre[:2]) < 0.03


# Initial states the LiberoLong experts used to fail: the hand knocking a moka pot over on
# its way to the knob (T08/1, when T08's stove still started off), the wrist at its limit
# (T08/11), a second pot's handle hitting the first (T08/15), the open fingers wedging the
# basket's wall (T01/8), no room left for the butter (T01/18).
@pytest.mark.parametrize(("task", "state"), [(8, 1), (8, 11), (8, 15), (1, 8), (1, 18)])
def test_long_expert_solves_formerly_failing_states(scripted_episodes, task, state):
    (result,) = scripted_episodes("libero_long", task, [state])
    assert result.success, result


def _phase_trace(version: int) -> list[tuple[str, np.ndarray, float]]:
    """(phase, action, finger opening) per step of LiberoSpatial T00 from state 0."""
    from flowvla_bench.envs.task_env import TaskSuiteEnv

    env = TaskSuiteEnv(suite="libero_spatial", task=0, obs_mode="proprio")
    try:
        env.reset(options={"init_state": 0})
        expert, trace = ScriptedExpert(env.scene, version=version), []
        for _ in range(220):
            phase = expert._skill.phases[expert._phase].name if expert._skill else "-"
            action = expert.act()
            _, _, terminated, _, _ = env.step(action)
            trace.append((phase, action, float(env.proprio()[6])))
            if terminated:
                break
        return trace
    finally:
        env.close()


def test_expert_v2_lifts_once_the_fingers_stop_and_ramps_up():
    """v1 closes for a fixed 10 steps, the fingers still moving, then jumps to full lift
    speed; v2 closes until the fingers are still, then ramps the lift up."""
    for version in (1, 2):
        trace = _phase_trace(version)
        names = [p for p, _, _ in trace]
        close = [i for i, p in enumerate(names) if p == "close"]
        lift = names.index("lift")
        moving = abs(trace[lift - 1][2] - trace[lift - 2][2])
        first_dz = trace[lift][1][2]
        if version == 1:
            assert len(close) == 10 and moving > FINGERS_STILL and first_dz > 0.99
        else:
            assert len(close) > 10 and moving < FINGERS_STILL, "v2 lifts with still fingers"
            assert 0 < first_dz <= 1 / RAMP_STEPS + 1e-9, f"v2's first lift step {first_dz}"


def _turn_object(scene, name: str, yaw: float) -> None:
    """Turn a free object about z by ``yaw`` where it stands."""
    import mujoco

    joint = scene.entity(name).model.joints[0]
    qpos = scene.sim.data.get_joint_qpos(joint).copy()
    turn = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    mujoco.mju_mulQuat(qpos[3:], turn, qpos[3:].copy())
    scene.sim.data.set_joint_qpos(joint, qpos)
    mujoco.mj_forward(scene.mj_model, scene.mj_data)


def _run_expert(env, expert, steps: int, watch) -> bool:
    """Step the expert for at most ``steps``, calling ``watch(skill)`` after each ``act()``;
    whether the episode ended in success."""
    for _ in range(steps):
        action = expert.act()
        watch(expert._skill)
        _, _, terminated, _, info = env.step(action)
        if terminated:
            return bool(info["success"])
    return False


def test_expert_v3_turns_to_the_grasp_yaw_only_above_the_object():
    """LiberoObject T01 with the cream cheese box turned 38 degrees off the fingers: v2 turns
    from the first step; v3 holds its yaw until the hand is over the box, then grasps it."""
    from flowvla_bench.envs.task_env import TaskSuiteEnv
    from flowvla_bench.experts.skills import LATE_TURN_RADIUS

    for version in (2, 3):
        env = TaskSuiteEnv(suite="libero_object", task=1, obs_mode="proprio")
        try:
            env.reset(options={"init_state": 0})
            _turn_object(env.scene, "cream_cheese_1", np.radians(38))
            expert = ScriptedExpert(env.scene, version=version)
            before, over = [], [False]  # yaws until the hand is over the box

            def watch(skill, before=before, over=over):
                if skill is not None and not over[0]:
                    over[0] = np.linalg.norm(skill.eef()[:2] - skill.grip[:2]) <= LATE_TURN_RADIUS
                    before.extend([] if over[0] else [skill.current_yaw()])

            success = _run_expert(env, expert, 280, watch)
        finally:
            env.close()
        turned = np.degrees(abs(np.angle(np.exp(1j * (np.array(before) - before[0])))))
        assert success, f"v{version} failed the task"
        if version == 2:
            assert turned[:10].max() > 10, "v2 turns in its first steps"
        else:
            assert turned.max() < 2, "v3 keeps its yaw until the hand is over the box"


def test_expert_v4_pushes_the_plate_without_lifting_it():
    """LiberoGoal T05 "push the plate to the front of the stove": v2 carries the plate by its
    rim; v4 slides it there with the closed fingers, the plate never off the table."""
    from flowvla_bench.envs.task_env import TaskSuiteEnv
    from flowvla_bench.experts.skills import PickPlace, Push

    for version, skill_type in ((2, PickPlace), (4, Push)):
        env = TaskSuiteEnv(suite="libero_goal", task=5, obs_mode="proprio")
        try:
            env.reset(options={"init_state": 1})
            expert = ScriptedExpert(env.scene, version=version)
            expert.act()
            assert isinstance(expert._skill, skill_type), f"v{version}: {expert._skill}"
            start_z, highest, success = env.scene.body_pos("plate_1")[2], 0.0, False
            for _ in range(env.suite.max_episode_steps):
                _, _, terminated, _, info = env.step(expert.act())
                highest = max(highest, env.scene.body_pos("plate_1")[2] - start_z)
                if terminated:
                    success = bool(info["success"])
                    break
        finally:
            env.close()
        assert success, f"v{version} failed the task"
        assert (highest < 0.005) == (version == 4), f"v{version} raised the plate {highest} m"


def test_expert_opens_a_shut_drawer_the_goal_only_puts_into():
    """LIBERO's own "open the top drawer and put the bowl inside" states only the In: the
    expert opens the drawer first, then places the bowl (LiberoGoal T03 without its Open)."""
    from flowvla_bench.envs.task_env import TaskSuiteEnv
    from flowvla_bench.experts.skills import Drawer, PickPlace

    env = TaskSuiteEnv(suite="libero_goal", task=3, obs_mode="proprio")
    try:
        env.reset(options={"init_state": 0})
        into = [f for f in env.scene.task.goal if f.predicate == "In"]
        expert = ScriptedExpert(env.scene, goal=into)
        skills = []
        success = _run_expert(env, expert, env.suite.max_episode_steps, lambda skill: skills.extend(
            [type(skill)] if skill is not None and type(skill) not in skills else []))
    finally:
        env.close()
    assert skills == [Drawer, PickPlace], skills
    assert success, "the bowl is not in the opened drawer"


def test_unknown_expert_version_is_refused(drawer_scene):
    from flowvla_bench.harness.builtin_agents import ScriptedAgent

    with pytest.raises(ValueError, match="expert version 5.*valid: 1, 2, 3, 4"):
        ScriptedExpert(drawer_scene, version=5)
    with pytest.raises(ValueError, match="expert version 5.*valid: 1, 2, 3, 4"):
        ScriptedAgent(version="5")
