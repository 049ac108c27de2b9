"""Domain-shift variants: parsing, ids, look factors (image changes, physics does not), the
camera factor (agentview only), the base scene (bit-identical), distractors, protocols."""

import functools

import gymnasium as gym
import numpy as np
import pytest
import rollouts
from gymnasium.utils.env_checker import check_env

import flowvla_bench  # noqa: F401  (registers the ids)
from flowvla_bench.envs.distractors import distractor_names
from flowvla_bench.envs.protocols import PROTOCOLS, aggregate_success, protocol_variants
from flowvla_bench.envs.registration import register_variant_envs, variant_id
from flowvla_bench.envs.suites import SUITES
from flowvla_bench.envs.task_env import TaskSuiteEnv
from flowvla_bench.envs.variants import FACTORS, ROBUSTNESS_FACTORS, parse_variant

VARIANT_IDS = register_variant_envs()
# every level that changes the image and leaves physics alone: the looks and sensor noise
LOOK_LEVELS = [f"{f}={lv}" for f, levels in FACTORS.items() for lv, level in levels.items()
               if level.look is not None or level.sensor is not None]
STEPS = np.random.default_rng(3).uniform(-1, 1, (4, 7))


rollout = functools.partial(rollouts.rollout, steps=STEPS)


# ------------------------------------------------------------------ parsing and ids
def test_parse_is_canonical_and_accepts_mappings():
    v = parse_variant("camera=alt1, lighting=darker")
    assert str(v) == "lighting=darker,camera=alt1"
    assert parse_variant({"camera": "alt1", "lighting": "darker"}) == v
    assert parse_variant("").is_base and parse_variant(None).is_base
    assert v.level("camera") == "alt1" and v.level("table") is None


@pytest.mark.parametrize("spec, message", [
    ("lightning=darker", r"unknown variant factor 'lightning'.*lighting: darker, brighter"),
    ("lighting=dim", r"unknown level 'dim' for variant factor 'lighting'.*darker, brighter"),
    ("lighting", r"not factor=level"),
    ("camera=alt1,camera=alt2", r"given twice"),
])
def test_bad_variants_list_the_valid_ones(spec, message):
    with pytest.raises(ValueError, match=message):
        parse_variant(spec)
    with pytest.raises(ValueError, match=message):
        TaskSuiteEnv(task=0, variant=spec)


def test_factor_table_meets_the_issue():
    assert set(FACTORS["lighting"]) == {"darker", "brighter", "warm", "side"}
    assert len(FACTORS["table"]) >= 3 and len(FACTORS["background"]) >= 2
    assert set(FACTORS["distractors"]) == {"few", "more"}
    assert set(FACTORS["camera"]) == {"alt1", "alt2"} and len(FACTORS["robot_color"]) >= 2


def test_every_suite_gets_an_id_per_variant_level():
    for suite in SUITES.values():
        if not suite.task_files:
            continue
        for factor, levels in FACTORS.items():
            for level in levels:
                env_id = variant_id(suite.id_stem, factor, level)
                assert env_id in VARIANT_IDS, f"{env_id} not registered"
                assert gym.spec(env_id).kwargs["variant"] == f"{factor}={level}"
                assert gym.spec(env_id).max_episode_steps == suite.max_episode_steps
    assert "FlowVLA/LiberoSpatial-RobotColor-Red-v0" in VARIANT_IDS
    if SUITES.get("simpler_carrot_on_plate") and SUITES["simpler_carrot_on_plate"].task_files:
        assert "FlowVLA/SimplerCarrotOnPlate-Lighting-Darker-v0" in VARIANT_IDS


def test_protocols_are_data_the_harness_can_read():
    assert protocol_variants("visual_matching") == {"base": [""]}
    agg = protocol_variants("variant_aggregation")
    assert set(agg) == set(FACTORS) - set(ROBUSTNESS_FACTORS), "SimplerEnv's factors only"
    assert agg["camera"] == ["camera=alt1", "camera=alt2"]
    success = {v: (1.0 if v.startswith("camera") else 0.5)
               for levels in PROTOCOLS["variant_aggregation"].values() for v in levels}
    out = aggregate_success(success)
    assert out["camera"] == 1.0 and out["lighting"] == 0.5
    assert out["all"] == pytest.approx((1.0 + 0.5 * (len(agg) - 1)) / len(agg))
    with pytest.raises(ValueError, match="needs results"):
        aggregate_success({"camera=alt1": 1.0})


# ------------------------------------------------------------------ the base scene
def test_base_variant_is_bit_identical_to_no_variant(env, base):
    """"" and an explicit base reset after a variant give exactly the env without variants."""
    rollout(env, "lighting=darker,table=wood,camera=alt2,robot_color=red")
    for variant in ("", None):
        frames, states, info = rollout(env, variant)
        assert info["variant"] == ""
        for a, b in zip(frames, base[0], strict=True):
            for key in a:
                assert np.array_equal(a[key], b[key]), f"{key} differs from the base scene"
        for a, b in zip(states, base[1], strict=True):
            assert np.array_equal(a, b), "physical state differs from the base scene"


# ------------------------------------------------------------------ look factors
@pytest.mark.parametrize("variant", LOOK_LEVELS)
def test_look_variant_changes_the_image_not_the_physics(env, base, variant):
    frames, states, info = rollout(env, variant)
    assert info["variant"] == variant
    change = np.abs(frames[0]["agentview_rgb"].astype(int) - base[0][0]["agentview_rgb"]).mean()
    assert change > 1.0, f"{variant} barely changes the agentview (mean |diff| {change:.2f})"
    for a, b in zip(states, base[1], strict=True):
        assert np.array_equal(a, b), f"{variant} changed the physical state"
    for a, b in zip(frames, base[0], strict=True):
        assert np.array_equal(a["proprio"], b["proprio"])


@pytest.mark.parametrize("variant", ["camera=alt1", "camera=alt2"])
def test_camera_variant_changes_only_the_agentview(env, base, variant):
    frames, _, _ = rollout(env, variant)
    for a, b in zip(frames, base[0], strict=True):
        assert np.array_equal(a["eye_in_hand_rgb"], b["eye_in_hand_rgb"])
        assert not np.array_equal(a["agentview_rgb"], b["agentview_rgb"])


def test_variant_is_the_same_whether_applied_before_or_after_the_first_render(env):
    """A variant given at construction (before the renderer exists, so before the low-poly
    robot recolouring) looks exactly like one given at reset after rendering."""
    spec = "robot_color=blue,camera=alt1,lighting=warm"
    before, after = rollouts.before_and_after_first_render(env, spec, steps=STEPS)
    for a, b in zip(before, after, strict=True):
        for key in a:
            assert np.array_equal(a[key], b[key]), f"{key} depends on when the variant applied"


def test_robot_color_recolours_the_full_visual_meshes_too():
    env = TaskSuiteEnv(task=0, camera_size=64, robot_mesh="full", obs_mode="rgb")
    try:
        plain = env.reset(options={"init_state": 0})[0]["agentview_rgb"].astype(int)
        red = env.reset(options={"init_state": 0, "variant": "robot_color=red"})[0]
        diff = np.abs(red["agentview_rgb"].astype(int) - plain).sum(-1) > 30
        assert diff.sum() > 20, "the full-mesh robot should change colour"
        changed = red["agentview_rgb"][diff].astype(int)
        assert np.mean(changed[:, 0] - changed[:, 2]) > 30, "the changed pixels should be red"
    finally:
        env.close()


# ------------------------------------------------------------------ distractors
@pytest.fixture(scope="module")
def distracted():
    env = TaskSuiteEnv(task=0, camera_size=64, variant="distractors=more")
    yield env
    env.close()


def test_distractors_are_extra_objects_outside_the_goal(distracted, env):
    distracted.reset(options={"init_state": 0})
    scene = distracted.unwrapped.scene
    names = distractor_names(scene)
    assert len(names) == 4
    goal_args = {a for fact in scene.task.goal for a in fact.args}
    goal_cats = {scene.entities[n].category for n in goal_args if n in scene.entities}
    for n in names:
        assert n not in goal_args and n not in scene.task.obj_of_interest
        assert scene.entities[n].category not in goal_cats, f"{n} looks like a goal object"
        assert not any(n in fact.args for fact in scene.task.init)
    assert set(scene.entities) - set(names) == set(env.unwrapped.scene.entities)


def test_distractors_leave_the_task_objects_where_they_were(distracted, env):
    env.reset(options={"init_state": 2})
    obs, _ = distracted.reset(options={"init_state": 2})
    base_scene, scene = env.unwrapped.scene, distracted.unwrapped.scene
    base_names = list(base_scene.entities)
    for n in base_names:  # set from the same fixed state: exactly where they were
        assert np.array_equal(scene.body_pos(n), base_scene.body_pos(n)), n
    assert np.array_equal(obs["proprio"], env.unwrapped.proprio())
    touching = {pair for pair in scene.contacts()
                if any(scene.names[i].startswith("distractor") for i in pair if i >= 0)}
    assert all(-1 in pair for pair in touching), f"distractors touch more than the table: " \
        f"{[[scene.names[i] if i >= 0 else i for i in p] for p in touching]}"
    start = {n: scene.body_pos(n) for n in scene.entities}
    hold = np.array([0, 0, 0, 0, 0, 0, -1.0])
    for _ in range(10):
        distracted.step(hold)
        env.step(hold)
    for n in base_names:  # nothing the distractors do moves the task's objects
        assert np.linalg.norm(scene.body_pos(n) - base_scene.body_pos(n)) < 1e-3, n
    for n in distractor_names(scene):  # placed at rest
        assert np.linalg.norm(scene.body_pos(n) - start[n]) < 2e-3, f"{n} was not at rest"


def test_distractor_placement_is_fixed_per_init_state(distracted):
    distracted.reset(seed=1, options={"init_state": 5})
    scene = distracted.unwrapped.scene
    first = {n: scene.body_pos(n) for n in distractor_names(scene)}
    distracted.reset(seed=2, options={"init_state": 6})
    distracted.reset(seed=3, options={"init_state": 5})
    for n, pos in first.items():
        assert np.array_equal(scene.body_pos(n), pos)


def test_distractors_change_the_image(distracted, base):
    obs, info = distracted.reset(options={"init_state": 0})
    assert info["variant"] == "distractors=more"
    assert not np.array_equal(obs["agentview_rgb"], base[0][0]["agentview_rgb"])


def test_reset_option_switches_distractors_off_and_on(distracted, base):
    obs, _ = distracted.reset(options={"init_state": 0, "variant": ""})
    assert not distractor_names(distracted.unwrapped.scene)
    assert np.array_equal(obs["agentview_rgb"], base[0][0]["agentview_rgb"])
    distracted.reset(options={"init_state": 0})
    assert len(distractor_names(distracted.unwrapped.scene)) == 4


# ------------------------------------------------------------------ check_env
DEFAULT_CHECKED = ["FlowVLA/LiberoSpatial-Lighting-Darker-v0",
                   "FlowVLA/LiberoSpatial-Distractors-Few-v0"]


@pytest.mark.parametrize("env_id", DEFAULT_CHECKED)
def test_check_env_passes_on_variant_ids(env_id):
    env = gym.make(env_id, camera_size=32, task=0)  # one task: one scene build, not several
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("env_id", VARIANT_IDS)
def test_check_env_passes_on_every_variant_id(env_id):
    env = gym.make(env_id, camera_size=32)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()
