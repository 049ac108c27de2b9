"""The robustness factors (robot_init, layout, object_yaw, language, sensor_noise): parsing,
per-episode
seeding, physical factors start at rest and differ from the base, language and sensor noise
leave physics alone, check_env, the robustness protocol and its paired per-axis table."""

import functools
import json
import tomllib

import gymnasium as gym
import numpy as np
import pytest
import rollouts
from gymnasium.utils.env_checker import check_env
from rollouts import physical_state

import flowvla_bench  # noqa: F401  (registers the ids)
from flowvla_bench.envs import perturbations
from flowvla_bench.envs.instructions import PARAPHRASE_FILE, paraphrases, synonyms
from flowvla_bench.envs.protocols import protocol_variants, protocols_variants
from flowvla_bench.envs.registration import variant_id
from flowvla_bench.envs.suites import SUITES
from flowvla_bench.envs.variants import FACTORS, ROBUSTNESS_FACTORS, episode_rng, parse_variant
from flowvla_bench.sim.init_states import HOLD, MAX_DRIFT

STEPS = np.random.default_rng(5).uniform(-1, 1, (3, 7))
PHYSICAL = [f"{f}={lv}" for f in ("robot_init", "layout", "object_yaw") for lv in FACTORS[f]]


rollout = functools.partial(rollouts.rollout, steps=STEPS)


def assert_same_frames(a, b, what):
    for x, y in zip(a, b, strict=True):
        for key in x:
            assert np.array_equal(x[key], y[key]), f"{what}: {key} differs"


def assert_same_states(a, b, what):
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y), f"{what}: the physical state differs"




def arm_qpos(env) -> np.ndarray:
    scene = env.unwrapped.scene
    return scene.mj_data.qpos[scene.robots[0]._ref_joint_pos_indexes].copy()


def object_positions(env) -> dict[str, np.ndarray]:
    scene = env.unwrapped.scene
    return {n: scene.body_pos(n) for n, e in scene.entities.items() if not e.info.fixture}


# ------------------------------------------------------------------ parsing and seeding
def test_new_levels_parse_and_bad_ones_list_the_valid_levels():
    v = parse_variant("sensor_noise=high, robot_init=small,language=synonym")
    assert str(v) == "robot_init=small,language=synonym,sensor_noise=high"
    assert [f for f, _, _ in v.levels("start")] == ["robot_init"]
    assert set(FACTORS["robot_init"]) == set(FACTORS["layout"]) == {"small", "large"}
    assert set(FACTORS["language"]) == {"paraphrase1", "paraphrase2", "paraphrase3", "synonym"}
    assert set(FACTORS["sensor_noise"]) == {"low", "high"}
    with pytest.raises(ValueError, match=r"unknown level 'huge' for variant factor "
                                         r"'robot_init'; valid levels: small, large"):
        parse_variant("robot_init=huge")
    with pytest.raises(ValueError, match=r"layout: small, large.*sensor_noise: low, high"):
        parse_variant("lay_out=small")


def test_episode_streams_depend_on_the_episode_and_level_not_on_global_state():
    np.random.seed(1)
    first = episode_rng((0, 3), "layout", "small", 0).random(4)
    np.random.seed(2)
    np.random.random(10)
    assert np.array_equal(episode_rng((0, 3), "layout", "small", 0).random(4), first)
    for other in (episode_rng((0, 4), "layout", "small", 0), episode_rng((1, 3), "layout",
                  "small", 0), episode_rng((0, 3), "layout", "large", 0),
                  episode_rng((0, 3), "layout", "small", 1)):
        assert not np.array_equal(other.random(4), first)


# ------------------------------------------------------------------ robot_init and layout
@pytest.mark.parametrize("variant", PHYSICAL)
def test_physical_factor_is_reproducible_and_differs_from_the_base(env, base, variant):
    frames, states, info = rollout(env, variant, seed=1)
    assert info["variant"] == variant
    rollout(env, variant, init_state=3, seed=2)  # another episode in between
    again = rollout(env, variant, seed=3)  # the reset seed does not matter either
    assert_same_states(again[1], states, f"{variant} twice")
    assert_same_frames(again[0], frames, f"{variant} twice")
    assert not np.array_equal(states[0], base[1][0]), f"{variant} left the start state as it was"
    assert not np.array_equal(frames[0]["agentview_rgb"], base[0][0]["agentview_rgb"])
    assert info["instruction"] == base[2]["instruction"]


@pytest.mark.parametrize("level", list(FACTORS["robot_init"]))
def test_robot_init_turns_every_joint_and_starts_at_rest_clear_of_everything(env, level):
    env.reset(options={"init_state": 0})
    home, objects = arm_qpos(env), object_positions(env)
    env.reset(options={"init_state": 0, "variant": f"robot_init={level}"})
    max_rad = FACTORS["robot_init"][level].start.max_rad
    turned = np.abs(arm_qpos(env) - home)
    assert np.all(turned >= max_rad / 2 - 1e-9) and np.all(turned <= max_rad + 1e-9), turned
    for name, pos in object_positions(env).items():
        assert np.array_equal(pos, objects[name]), f"robot_init moved {name}"
    scene = env.unwrapped.scene
    assert perturbations._robot_contact(scene) is None
    start, start_objects = arm_qpos(env), object_positions(env)
    for _ in range(10):
        env.step(HOLD)
    assert np.abs(arm_qpos(env) - start).max() < 2e-3, "the arm drifts from its new start pose"
    for name, pos in object_positions(env).items():
        assert np.linalg.norm(pos - start_objects[name]) < MAX_DRIFT, f"{name} is not at rest"


def table_objects(scene) -> list[str]:
    on_table = [n for n, s in perturbations._supports(scene).items() if s == "main_table"]
    assert on_table, "the task has objects on table regions"
    return on_table


def assert_objects_moved_alone(env, info, home, factor: str) -> None:
    """The arm is where it was, the goal does not hold, and the objects are at rest."""
    assert np.allclose(arm_qpos(env), home, atol=1e-6), f"{factor} moved the arm"
    assert not info["success"] and not env.unwrapped.scene._check_success()
    start = object_positions(env)
    for _ in range(10):
        env.step(HOLD)
    for name, pos in object_positions(env).items():
        assert np.linalg.norm(pos - start[name]) < MAX_DRIFT, f"{name} is not at rest"


@pytest.mark.parametrize("level", list(FACTORS["layout"]))
def test_layout_shifts_objects_within_reach_of_their_regions_at_rest_not_solved(env, level):
    env.reset(options={"init_state": 0})
    home, objects = arm_qpos(env), object_positions(env)
    _, info = env.reset(options={"init_state": 0, "variant": f"layout={level}"})
    max_m = FACTORS["layout"][level].start.max_m
    scene = env.unwrapped.scene
    moved = {n: np.linalg.norm(pos[:2] - objects[n][:2])
             for n, pos in object_positions(env).items()}
    on_table = table_objects(scene)
    for n in on_table:  # set max_m/2..max_m away, then settled (a few mm)
        assert max_m / 2 - 0.005 < moved[n] < max_m + 0.005, f"{n} moved {moved[n]:.3f} m"
    assert_objects_moved_alone(env, info, home, "layout")


def object_yaws(env) -> dict[str, float]:
    scene = env.unwrapped.scene
    d = scene.mj_data
    return {n: float(np.arctan2(*d.xmat[scene.mj_model.body(e.model.root_body).id][[3, 0]]))
            for n, e in scene.entities.items() if not e.info.fixture}


@pytest.mark.parametrize("level", list(FACTORS["object_yaw"]))
def test_object_yaw_turns_table_objects_where_they_stand_at_rest_not_solved(env, level):
    env.reset(options={"init_state": 0})
    home, objects, yaws = arm_qpos(env), object_positions(env), object_yaws(env)
    _, info = env.reset(options={"init_state": 0, "variant": f"object_yaw={level}"})
    turn = FACTORS["object_yaw"][level].start
    scene = env.unwrapped.scene
    on_table = table_objects(scene)
    now = object_yaws(env)
    for n in on_table:  # turned min_rad..max_rad, then settled; it stays where it stood
        turned = abs(np.angle(np.exp(1j * (now[n] - yaws[n]))))
        assert turn.min_rad - 0.02 < turned < turn.max_rad + 0.02, f"{n} turned {turned:.2f}"
        assert np.linalg.norm(object_positions(env)[n][:2] - objects[n][:2]) < 0.005, n
    assert_objects_moved_alone(env, info, home, "object_yaw")


@pytest.mark.parametrize("factor", ["robot_init", "layout", "object_yaw"])
def test_different_init_states_get_different_perturbations(env, factor):
    offsets = []
    for state in (0, 1):
        env.reset(options={"init_state": state})
        before = physical_state(env)
        env.reset(options={"init_state": state, "variant": f"{factor}=small"})
        offsets.append(physical_state(env) - before)
    assert not np.allclose(offsets[0], offsets[1], atol=1e-4)


def test_base_episode_after_a_physical_factor_is_the_base(env, base):
    rollout(env, "robot_init=large,layout=large")
    frames, states, _ = rollout(env, "")
    assert_same_states(states, base[1], "base after robot_init")
    assert_same_frames(frames, base[0], "base after robot_init")


def test_no_valid_draw_is_an_error_that_says_why(env, monkeypatch):
    monkeypatch.setattr(perturbations, "MAX_TRIES", 3)
    monkeypatch.setattr(perturbations, "_robot_contact", lambda scene: "the arm touches plate_1")
    with pytest.raises(RuntimeError, match=r"T00_.*\.bddl: no valid start for robot_init=small "
                       r"from init state 2 in 3 tries \(rejected: 3x the arm touches plate_1"):
        env.reset(options={"init_state": 2, "variant": "robot_init=small"})


# ------------------------------------------------------------------ language
@pytest.mark.parametrize("level", list(FACTORS["language"]))
def test_language_changes_the_instruction_and_nothing_else(env, base, level):
    frames, states, info = rollout(env, f"language={level}")
    suite = env.unwrapped.suite
    original = base[2]["instruction"]
    expected = (synonyms(original) if level == "synonym" else
                paraphrases(suite.task_files[0], suite.task_names[0])[int(level[-1]) - 1])
    assert info["instruction"] == env.unwrapped.instruction == expected != original
    assert_same_states(states, base[1], f"language={level}")
    assert_same_frames(frames, base[0], f"language={level}")


def test_synonyms_keep_the_meaning_and_swap_in_one_pass():
    assert synonyms("pick up the black bowl between the plate and the ramekin and place it "
                    "on the plate") == ("grab the black bowl between the dish and the ramekin "
                                        "and put it on the dish")
    assert synonyms("put the bowl in the basket and place it") == \
        "place the bowl in the bin and put it"
    assert synonyms("put both moka pots on the stove") == "place both espresso pots on the cooktop"
    assert synonyms("compute the output") == "compute the output", "whole words only"


def test_every_task_has_three_distinct_paraphrases_and_a_synonym_rewording():
    for suite in SUITES.values():
        if not suite.task_files:
            continue
        path = suite.task_files[0].parent / PARAPHRASE_FILE
        keys = set(tomllib.loads(path.read_text()))
        assert keys == set(suite.task_names), f"{path}: keys are not the task names"
        for task_file, name in zip(suite.task_files, suite.task_names, strict=True):
            original = task_file.read_text().split("(:language", 1)[1].split(")", 1)[0].strip()
            texts = paraphrases(task_file, name)
            assert len(set(texts)) == len(texts) >= 3, f"{suite.name}/{name}"
            assert original not in texts, f"{suite.name}/{name}: a paraphrase is the original"
            assert synonyms(original) != original, f"{suite.name}/{name}: no synonym applies"


def test_missing_paraphrases_say_where_they_belong(tmp_path):
    task = tmp_path / "my_task.bddl"
    with pytest.raises(ValueError, match=rf"has 0 paraphrases in {tmp_path / PARAPHRASE_FILE}"
                                         r".*add my_task = .*language=synonym"):
        paraphrases(task, "my_task")


# ------------------------------------------------------------------ sensor noise
@pytest.mark.parametrize("level", list(FACTORS["sensor_noise"]))
def test_sensor_noise_changes_pixels_not_physics_and_is_reproducible(env, base, level):
    variant = f"sensor_noise={level}"
    frames, states, _ = rollout(env, variant)
    assert_same_states(states, base[1], variant)
    space = env.observation_space
    for i, (f, b) in enumerate(zip(frames, base[0], strict=True)):
        assert space.contains(f), f"frame {i} is outside the observation space"
        assert np.array_equal(f["proprio"], b["proprio"])
        for cam in ("agentview_rgb", "eye_in_hand_rgb"):
            assert not np.array_equal(f[cam], b[cam]), f"{cam} of frame {i} is unchanged"
    noise = [f["agentview_rgb"].astype(int) - b["agentview_rgb"] for f, b in
             zip(frames, base[0], strict=True)]
    assert not np.array_equal(noise[0], noise[1]), "every frame gets its own noise"
    again, _, _ = rollout(env, variant)
    assert_same_frames(again, frames, f"{variant} twice")


def test_sensor_noise_jitter_is_per_episode_and_undone_by_the_base(env):
    m = env.unwrapped.scene.mj_model
    cams = [m.camera("agentview").id, m.camera("robot0_eye_in_hand").id]
    env.reset(options={"init_state": 0})
    base_pos = m.cam_pos[cams].copy()
    poses = []
    for state in (0, 1):
        env.reset(options={"init_state": state, "variant": "sensor_noise=high"})
        poses.append(m.cam_pos[cams].copy())
        assert np.all(np.linalg.norm(poses[-1] - base_pos, axis=1) > 0), "both cameras move"
    assert not np.array_equal(poses[0], poses[1])
    env.reset(options={"init_state": 0})
    assert np.array_equal(m.cam_pos[cams], base_pos)


def test_sensor_noise_is_the_same_before_and_after_the_first_render(env):
    before, after = rollouts.before_and_after_first_render(env, "sensor_noise=low", steps=STEPS)
    assert_same_frames(before, after, "sensor noise applied before the renderer existed")


# ------------------------------------------------------------------ check_env
@pytest.mark.parametrize("variant", ["robot_init=large", "layout=small", "language=synonym",
                                     "sensor_noise=high"])
def test_check_env_passes_with_each_robustness_factor(variant):
    factor, level = variant.split("=")
    env = gym.make(variant_id("LiberoSpatial", factor, level), camera_size=32, task=0)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


# ------------------------------------------------------------------ protocol and table
def test_robustness_protocol_is_the_base_and_every_level_by_axis():
    protocol = protocol_variants("robustness")
    assert list(protocol) == ["base", *ROBUSTNESS_FACTORS]
    assert protocol["base"] == [""]
    for factor in ROBUSTNESS_FACTORS:
        assert protocol[factor] == [f"{factor}={lv}" for lv in FACTORS[factor]]
    flat = protocols_variants(["robustness"])
    assert flat[0] is None and len(flat) == 1 + sum(len(FACTORS[f]) for f in ROBUSTNESS_FACTORS)
    assert not set(ROBUSTNESS_FACTORS) & set(protocol_variants("variant_aggregation"))


def robustness_records():
    """Agent x on 2 tasks x 10 states x 2 training seeds. Base: seed 0 solves every state,
    seed 1 states 0-4. robot_init=small: like the base, except seed 0 fails states 0-4;
    robot_init=large fails everything; language=synonym is the base."""
    def ok(variant, seed, state):
        base = seed == 0 or state < 5
        return {"": base, "robot_init=small": base and not (seed == 0 and state < 5),
                "robot_init=large": False, "language=synonym": base}[variant]
    return [{"kind": "episode", "agent": "x", "suite": "libero_spatial", "task_index": t,
             "task": f"t{t}", "trial": s, "init_state": s, "train_seed": seed,
             "variant": v or None, "success": ok(v, seed, s)}
            for v in ("", "robot_init=small", "robot_init=large", "language=synonym")
            for t in range(2) for s in range(10) for seed in range(2)]


def test_robustness_table_pairs_each_axis_and_level_with_the_base_per_seed():
    from flowvla_bench.harness.tables import robustness_markdown, robustness_table

    rows = {key[2:]: r for key, r in robustness_table(robustness_records())}
    assert list(rows) == [("robot_init", "all"), ("robot_init", "small"),
                          ("robot_init", "large"), ("language", "synonym")]
    small = rows[("robot_init", "small")]
    assert small.n == 40, "pairs are (task, state, training seed)"
    assert (small.a, small.b, small.diff) == (0.75, 0.5, -0.25)
    assert (small.a_better, small.b_better) == (10, 0)
    assert small.ci_high < 0 and small.p_value < 0.01
    assert rows[("robot_init", "large")].diff == -0.75
    assert rows[("robot_init", "all")].diff == pytest.approx(-0.5), "mean over the axis levels"
    same = rows[("language", "synonym")]
    assert (same.diff, same.ci_low, same.ci_high) == (0.0, 0.0, 0.0)
    text = robustness_markdown(robustness_table(robustness_records()))
    assert "| x | libero_spatial | robot_init | small | 40 | 75.0% | 50.0% | -25.0 [" in text
    no_base = [r for r in robustness_records() if r["variant"] is not None]
    assert robustness_table(no_base) == [], "nothing to pair without base-scene records"


def test_table_command_adds_the_robustness_section_only_for_robustness_records(tmp_path,
                                                                               capsys):
    from flowvla_bench.cli import main

    records = robustness_records()
    path = tmp_path / "r.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    main(["table", str(path), "--format", "markdown"])
    out = capsys.readouterr().out
    assert "Robustness:" in out and "| x | libero_spatial | language | synonym | 40 |" in out
    path.write_text("".join(json.dumps(r) + "\n" for r in records if r["variant"] is None))
    main(["table", str(path)])
    assert "Robustness:" not in capsys.readouterr().out
