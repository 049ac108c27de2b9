"""LiberoGoal and LiberoLong: articulated fixtures drive predicates, multi-part goals, experts,
and building envs from LIBERO-dialect BDDL files."""

import json

import gymnasium as gym
import numpy as np
import pytest
from test_bddl import LIBERO_DIR

from flowvla_bench.envs.suites import NOOP_ACTION, bddl_file_suite, get_suite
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


BOWL_ON_PLATE = LIBERO_STYLE.format(extra="cookies").replace(
    "    (On cookies_1 kitchen_table_cabinet_init_region)\n", "").replace(
    "    cookies_1 - cookies\n", "")


def test_from_bddl_builds_a_libero_dialect_file(tmp_path, monkeypatch):
    """A room table, LIBERO category names (white_cabinet, cookies) and cached init states."""
    monkeypatch.setenv("FLOWVLA_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "bowl_on_plate.bddl"
    path.write_text(BOWL_ON_PLATE)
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


# ------------------------------------------------------------------ LIBERO's own 40 suite files
def _fit(path) -> dict[str, float]:
    """The scales ``BDDLScene`` would fit the file's objects with (no simulation built)."""
    from flowvla_bench.sim.bddl import canonical_table
    from flowvla_bench.sim.fit import fit_scales
    from flowvla_bench.sim.objects import object_info

    task = canonical_table(load_bddl(path))
    cats = {n: c for n, c in {**task.fixtures, **task.objects}.items() if c != "table"}
    models = {n: object_info(c).build(n) for n, c in cats.items()}
    return fit_scales(task, models, {n for n, c in cats.items() if object_info(c).fixture})


def test_our_suites_need_no_fit():
    """Fitting only shrinks what a layout cannot hold: every task under tasks/ keeps its
    full-size objects, hence its model and its init-state digest."""
    from flowvla_bench.envs.suites import SUITES

    fitted = {f.name: s for suite in SUITES.values() for f in suite.task_files
              if (s := _fit(f))}
    assert not fitted


def test_scaled_objects_shrink_every_length_and_full_size_is_unchanged():
    import xml.etree.ElementTree as ET

    from flowvla_bench.sim.objects import object_info
    from flowvla_bench.sim.objects.primitives import scaled

    info = object_info("plate")
    small = scaled(info, 0.8)
    assert small.build("plate_1").horizontal_radius == pytest.approx(0.8 * 0.09)
    assert small.grasp_offset == pytest.approx(0.8 * info.grasp_offset)
    assert small.grasp_height == pytest.approx(0.8 * info.grasp_height)
    basket = scaled(object_info("basket"), 0.5).build("basket_1").get_obj()
    site = next(s for s in basket.iter("site") if s.get("name").endswith("contain_region"))
    full = next(s for s in object_info("basket").build("basket_1").get_obj().iter("site")
                if s.get("name").endswith("contain_region"))
    assert [float(v) for v in site.get("size").split()] == pytest.approx(
        [0.5 * float(v) for v in full.get("size").split()])
    xml = [ET.tostring(i.build("plate_1").get_obj()) for i in (info, scaled(info, 1.0))]
    assert xml[0] == xml[1]
    with pytest.raises(ValueError, match="fixtures"):
        scaled(object_info("wooden_cabinet"), 0.9)


def test_init_state_errors_print_a_fix_that_works(tmp_path):
    spatial = get_suite("libero_spatial")
    assert spatial.init_states_fix(3) == ("regenerate with: flowvla-bench init-states "
                                          "--suite libero_spatial --tasks 3")
    path = tmp_path / "task.bddl"
    path.write_text(LIBERO_STYLE.format(extra="cookies"))
    loose = bddl_file_suite(path, init_states=2)
    assert f"rm {loose.init_states_file(0)}" in loose.init_states_fix(0)
    scene = BDDLScene(load_bddl(spatial.task_files[3]))
    try:
        with pytest.raises(FileNotFoundError, match="--suite libero_spatial --tasks 3"):
            load_init_states(tmp_path / "missing.npz", scene, spatial.init_states_fix(3))
    finally:
        scene.close()


LIBERO_SUITE_NAMES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
LIBERO_FILES = [pytest.param(f, id=f"{s}/{f.stem[:40]}") for s in LIBERO_SUITE_NAMES
                for f in sorted((LIBERO_DIR / s).glob("*.bddl"))] or [
    pytest.param(None, marks=pytest.mark.skip(reason="LIBERO bddl files not downloaded"))]


def test_a_folder_of_bddl_files_runs_as_a_suite(tmp_path, monkeypatch):
    """``run --suite FOLDER``: one task per file, only the states the trials use made (first,
    so every record names them), a LIBERO folder's step limit, file names without the path."""
    from flowvla_bench.commands.harness import evaluate
    from flowvla_bench.harness.agent import load_spec
    from flowvla_bench.harness.runner import RunConfig

    monkeypatch.setenv("FLOWVLA_CACHE", str(tmp_path / "cache"))
    folder = tmp_path / "libero_goal"
    folder.mkdir()
    for name in ("b_bowl_on_plate", "a_bowl_on_plate"):
        (folder / f"{name}.bddl").write_text(BOWL_ON_PLATE)
    suite = get_suite(str(folder))
    assert suite.step_limit() == 300 and suite.task_names == ["a_bowl_on_plate",
                                                              "b_bowl_on_plate"]
    assert get_suite(suite.name) == suite  # workers rebuild it from its name
    one = get_suite(f"bddl:{folder}@1")
    evaluate(RunConfig(spec=load_spec("random"), suite=one.name, tasks=[1], trials=1,
                       max_steps=5, out=tmp_path / "out"))
    [record] = [json.loads(line) for line in
                (tmp_path / "out" / "random_bddl-libero_goal@1.jsonl").read_text().splitlines()]
    assert record["suite"] == one.name and record["task"] == "b_bowl_on_plate"
    assert record["init_states"] == one.init_states_digest([1]) is not None
    assert one.init_states_digest() is None  # task 0's state was never made
    env = gym.make("FlowVLA/BDDLSuite-v0", suite=one.name, task=1, obs_mode="proprio")
    env.reset(options={"init_state": 0})
    env.close()
    for bad, match in ((tmp_path, "not a folder of .bddl task files"),
                       (f"bddl:{folder}@two", "number of initial states")):
        with pytest.raises(ValueError, match=match):
            get_suite(str(bad))
    with pytest.raises(ValueError, match="gym.make"):
        gym.make("FlowVLA/BDDLSuite-v0", suite="libero_goal")


@pytest.mark.skipif(not LIBERO_DIR.is_dir(), reason="LIBERO bddl files not downloaded")
def test_libero_layouts_fit_our_objects_where_they_are_too_large():
    """LIBERO's plate is about 15 cm across, ours 18: between LIBERO's bowl and ramekin
    regions, and beside its cabinet, ours is shrunk; its grocery scenes keep full size."""
    spatial = _fit(LIBERO_DIR / "libero_spatial" / (
        "pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate"
        ".bddl"))
    assert 0.7 <= spatial["plate_1"] < 0.85
    goal = _fit(LIBERO_DIR / "libero_goal" / "put_the_bowl_on_the_plate.bddl")
    assert set(goal) == {"plate_1"}
    assert not _fit(LIBERO_DIR / "libero_object" /
                    "pick_up_the_ketchup_and_place_it_in_the_basket.bddl")


@pytest.mark.slow  # 40 files, each built, its 2 states generated and checked at rest
@pytest.mark.parametrize("path", LIBERO_FILES)
def test_every_libero_suite_file_builds_rests_and_steps(path, tmp_path, monkeypatch):
    monkeypatch.setenv("FLOWVLA_CACHE", str(tmp_path))
    env = gym.make("FlowVLA/FromBDDL-v0", bddl_file=str(path), init_states=2,
                   obs_mode="proprio")
    try:
        for state in range(2):
            obs, _ = env.reset(options={"init_state": state})
            for _ in range(3):
                obs, _, _, _, info = env.step(NOOP_ACTION)
            assert "failure_reason" not in info and env.observation_space.contains(obs)
    finally:
        env.close()
