"""Fast paths change cost, never what is measured: physics and observations stay bit-identical,
and the fast render path differs from the full one only where the robot is drawn."""

import numpy as np
import pytest

from flowvla_bench.envs.task_env import TaskSuiteEnv
from flowvla_bench.experts.scripted import ScriptedExpert
from flowvla_bench.sim.rendering import ROBOT_PREFIXES

CAMERAS = ("agentview", "robot0_eye_in_hand")


def _actions(env, n_expert: int, n_random: int) -> list[np.ndarray]:
    """Expert actions (reach, grasp, carry: contacts and the gripper) then random ones."""
    env.reset(options={"init_state": 1})
    expert = ScriptedExpert(env.scene)
    actions = []
    for _ in range(n_expert):
        actions.append(np.asarray(expert.act(), dtype=np.float64))
        env.step(actions[-1])
    return actions + list(np.random.default_rng(0).uniform(-1, 1, (n_random, 7)))


def _trajectory(robosuite_path: bool, actions, robot_mesh="lowpoly"):
    env = TaskSuiteEnv(suite="libero_spatial", task=0, camera_size=48, robot_mesh=robot_mesh)
    try:
        obs, _ = env.reset(options={"init_state": 1})
        env.scene.robosuite_observables = robosuite_path
        out = [(env.scene.mj_data.qpos.copy(), env.scene.mj_data.qvel.copy(), obs)]
        for a in actions:
            obs = env.step(a)[0]
            out.append((env.scene.mj_data.qpos.copy(), env.scene.mj_data.qvel.copy(), obs))
        return out
    finally:
        env.close()


@pytest.fixture(scope="module")
def actions():
    env = TaskSuiteEnv(suite="libero_spatial", task=0, obs_mode="proprio")
    try:
        return _actions(env, 70, 20)
    finally:
        env.close()


def test_lean_control_and_skipped_observables_keep_physics_and_observations_identical(actions):
    """``BDDLScene`` runs control substeps through ``LeanArmControl`` and skips robosuite's
    observables; robosuite's own path must give the very same bits."""
    lean, full = _trajectory(False, actions), _trajectory(True, actions)
    assert len(lean) == len(full) == len(actions) + 1
    for step, ((q1, v1, o1), (q2, v2, o2)) in enumerate(zip(lean, full, strict=True)):
        assert np.array_equal(q1, q2), f"qpos differs at step {step}"
        assert np.array_equal(v1, v2), f"qvel differs at step {step}"
        for key in o1:
            assert np.array_equal(o1[key], o2[key]), f"{key} differs at step {step}"
    # the trajectory did exercise the gripper and moved the arm
    assert np.ptp([q[7] for q, _, _ in lean]) > 0.01


@pytest.mark.parametrize("fast", ["hull", "lowpoly"])
def test_fast_and_full_robot_meshes_keep_physics_identical_and_masks_agree_off_robot(actions,
                                                                                      fast):
    env_low = TaskSuiteEnv(suite="libero_spatial", task=0, camera_size=64, robot_mesh=fast)
    env_full = TaskSuiteEnv(suite="libero_spatial", task=0, camera_size=64, robot_mesh="full")
    try:
        for env in (env_low, env_full):
            env.reset(options={"init_state": 1})
        checked = 0
        for i, a in enumerate(actions):
            env_low.step(a)
            env_full.step(a)
            assert np.array_equal(env_low.scene.mj_data.qpos, env_full.scene.mj_data.qpos), \
                f"physics differs between render paths at step {i}"
            if i % 15:
                continue
            model = env_low.scene.mj_model
            robot = np.array([(model.body(b).name or "").startswith(ROBOT_PREFIXES)
                              for b in range(model.nbody)] + [False])  # index -1: background
            for cam in CAMERAS:
                _, seg_low = env_low.renderer.render_depth_and_bodies(cam)
                _, seg_full = env_full.renderer.render_depth_and_bodies(cam)
                either_robot = robot[seg_low] | robot[seg_full]
                agree = seg_low == seg_full
                assert agree[~either_robot].all(), (
                    f"{cam}, step {i}: masks differ off the robot at "
                    f"{int((~agree & ~either_robot).sum())} pixels")
                # the robot is drawn in both, with a similar silhouette
                low, full = robot[seg_low].sum(), robot[seg_full].sum()
                assert (low == 0) == (full == 0)
                assert abs(int(low) - int(full)) <= 0.35 * max(low, full, 1)
                checked += 1
        assert checked >= 8
    finally:
        env_low.close()
        env_full.close()


def test_frustum_culling_leaves_every_image_and_mask_bit_identical(actions):
    env = TaskSuiteEnv(suite="libero_spatial", task=0, camera_size=64)
    try:
        env.reset(options={"init_state": 1})
        renderer = env.renderer
        assert renderer.cull, "culling is on by default (no shadows, no reflections)"
        culled_any = {cam: 0 for cam in CAMERAS}
        for i, a in enumerate(actions):
            env.step(a)
            if i % 10:
                continue
            for cam in CAMERAS:
                culled_any[cam] += len(renderer._outside(cam))
                images, masks = [], []
                for cull in (True, False):
                    renderer.cull = cull
                    images.append(renderer.render(cam))
                    masks.append(renderer.render_depth_and_bodies(cam))
                renderer.cull = True
                assert np.array_equal(*images), f"{cam}, step {i}: culling changed the image"
                assert np.array_equal(masks[0][1], masks[1][1]), f"{cam}, step {i}: mask"
                assert np.array_equal(masks[0][0], masks[1][0]), f"{cam}, step {i}: depth"
        assert culled_any["robot0_eye_in_hand"] > 0, "the wrist camera culls something"
    finally:
        env.close()


def test_coarse_tessellation_keeps_physics_and_masks_and_images_close(actions):
    """The coarse tessellation (the default) changes only curved silhouettes by a pixel or so,
    and rendering at all never changes the physics (the unrendered env is the reference)."""
    coarse = TaskSuiteEnv(suite="libero_spatial", task=0, camera_size=64)
    full = TaskSuiteEnv(suite="libero_spatial", task=0, camera_size=64, tessellation="full")
    unrendered = TaskSuiteEnv(suite="libero_spatial", task=0, obs_mode="proprio")
    try:
        for env in (coarse, full, unrendered):
            env.reset(options={"init_state": 1})
        slices = [env.scene.mj_model.vis.quality.numslices for env in (coarse, full)]
        assert slices[0] < slices[1]
        checked = 0
        for i, a in enumerate(actions):
            obs = [env.step(a)[0] for env in (coarse, full, unrendered)]
            assert np.array_equal(obs[0]["proprio"], obs[2]["proprio"])
            assert np.array_equal(coarse.scene.mj_data.qpos, unrendered.scene.mj_data.qpos), \
                f"physics differs from the unrendered env at step {i}"
            assert np.array_equal(full.scene.mj_data.qpos, unrendered.scene.mj_data.qpos)
            if i % 15:
                continue
            for key, cam in (("agentview_rgb", "agentview"),
                             ("eye_in_hand_rgb", "robot0_eye_in_hand")):
                seg = [env.renderer.render_depth_and_bodies(cam)[1] for env in (coarse, full)]
                agree = (seg[0] == seg[1]).mean()
                assert agree > 0.98, f"{cam}, step {i}: masks agree on only {agree:.1%}"
                a_img, b_img = (o[key].astype(np.float64) for o in obs[:2])
                psnr = 10 * np.log10(255**2 / max(((a_img - b_img) ** 2).mean(), 1e-12))
                assert psnr > 30, f"{cam}, step {i}: images {psnr:.1f} dB apart"
                checked += 1
        assert checked >= 8
    finally:
        for env in (coarse, full, unrendered):
            env.close()


def test_hull_path_draws_only_panda_link1_differently_from_the_collision_meshes(actions):
    """``robot_mesh="hull"`` swaps in a convex hull only where it has fewer triangles: on the
    Panda, link 1 alone. Every pixel off that link is the collision-mesh path's."""
    envs = {mesh: TaskSuiteEnv(suite="libero_spatial", task=0, camera_size=128, robot_mesh=mesh)
            for mesh in ("hull", "lowpoly")}
    try:
        model = envs["hull"].scene.mj_model
        for env in envs.values():
            env.reset(options={"init_state": 1})
        link1 = model.body("robot0_link1").id
        for i, a in enumerate(actions[:40]):
            obs = {mesh: env.step(a)[0] for mesh, env in envs.items()}
            if i % 10:
                continue
            hulls = envs["hull"].renderer._hulls
            assert {model.geom_bodyid[g] for g in hulls} == {link1}
            for key, cam in (("agentview_rgb", "agentview"),
                             ("eye_in_hand_rgb", "robot0_eye_in_hand")):
                on_link1 = np.zeros(obs["hull"][key].shape[:2], dtype=bool)
                for env in envs.values():
                    on_link1 |= env.renderer.render_depth_and_bodies(cam)[1] == link1
                differ = (obs["hull"][key] != obs["lowpoly"][key]).any(-1)
                assert not (differ & ~on_link1).any(), f"{cam}, step {i}: off link 1"
    finally:
        for env in envs.values():
            env.close()
