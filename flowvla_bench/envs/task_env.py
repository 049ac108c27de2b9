"""Gymnasium environment over one task or a whole suite of BDDL tasks."""

from __future__ import annotations

import logging
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from scipy.spatial.transform import Rotation

from flowvla_bench.envs import variants
from flowvla_bench.envs.cameras import CAMERA_NAMES, check_camera_size, check_cameras
from flowvla_bench.envs.distractors import place_distractors_on, with_distractors
from flowvla_bench.envs.instructions import reworded
from flowvla_bench.envs.perturbations import perturb_start
from flowvla_bench.envs.sensor_noise import PixelNoise
from flowvla_bench.envs.suites import INIT_STATES_PER_TASK, Suite, bddl_file_suite, get_suite
from flowvla_bench.sim.bddl import load_bddl
from flowvla_bench.sim.episode_metrics import EpisodeMetrics
from flowvla_bench.sim.init_states import (
    generate_init_states,
    load_init_states,
    save_init_states,
)
from flowvla_bench.sim.rendering import SceneRenderer, check_robot_mesh, check_tessellation
from flowvla_bench.sim.scene import CAMERAS, BDDLScene

logger = logging.getLogger(__name__)
# eef pos (3, m, world frame), eef axis-angle (3, norm <= pi), gripper finger qpos (2, m)
PROPRIO_LOW = np.array([-3.0] * 3 + [-3.2] * 3 + [-0.05] * 2, dtype=np.float32)
BAD_SIM_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS,
                    mujoco.mjtWarning.mjWARN_BADQVEL)


class TaskSuiteEnv(gym.Env):
    """LIBERO-style manipulation: Panda, OSC_POSE deltas at 20 Hz, language instruction.

    Args:
        suite: suite name, e.g. ``"libero_spatial"``.
        task: fix one task (index or name); ``None`` lets ``reset`` choose.
        camera_size: height and width of both camera images.
        obs_mode: ``"rgb"`` (images and proprio) or ``"proprio"`` (no rendering at all).
        robot_mesh: how the robot is drawn (``sim/rendering.py``): ``"hull"`` (its collision
            shapes, the fastest, default), ``"lowpoly"`` (its collision meshes) or ``"full"``
            (its visual meshes).
        tessellation: ``"coarse"`` (fast, default) or ``"full"`` (MuJoCo's) tessellation of
            round geoms and box faces (``sim/rendering.py``).
        render_mode: ``None`` or ``"rgb_array"`` (the agentview image).
        cameras: the cameras an ``rgb`` observation holds (``"agentview"``,
            ``"eye_in_hand"``; default both), as ``<camera>_rgb``: a camera nobody reads
            is not rendered.
        variant: domain-shift variant, e.g. ``"lighting=darker,camera=alt1"``
            (``envs/variants.py``); ``reset(options={"variant": ...})`` overrides it for
            one episode. ``None`` or ``""`` is the base scene. The robustness factors
            (``robot_init``, ``layout``, ``object_yaw``, ``language``, ``sensor_noise``) are
            drawn per episode from the task index, the init state and the level.

    ``skip_images_next_step()`` makes the next ``step`` draw no image: its observation
    repeats the last frames (still inside ``observation_space``), and its
    ``info["images_stale"]`` is True. ``wrappers.ObserveOnDemand`` uses it inside action
    chunks, whose observations nobody reads.

    Actions are 7 numbers (dx, dy, dz, droll, dpitch, dyaw, gripper; -1 opens, +1 closes).
    Values outside [-1, 1] are clipped; NaN, inf or a wrong shape raise ``ValueError``.
    ``reset(options={"task": i or name, "init_state": j})`` picks the task and the fixed
    initial state; without options both are drawn from the seeded ``np_random``.
    ``info["grasp"]`` says the task's source object was grasped at some step (partial
    success, ``sim/episode_metrics.py``). Suites with ``success_at_final_step`` (the Simpler
    ones) judge success by SimplerEnv's rule and do not terminate on success.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, suite: str | Suite = "libero_spatial", task: int | str | None = None,
                 camera_size: int = 128, obs_mode: str = "rgb", robot_mesh: str = "hull",
                 render_mode: str | None = None, variant: str | dict | None = None,
                 tessellation: str = "coarse", cameras: tuple[str, ...] = CAMERA_NAMES):
        check_tessellation(tessellation)  # now: the renderer is only made on first use
        check_robot_mesh(robot_mesh)
        check_camera_size(camera_size)
        if obs_mode not in ("rgb", "proprio"):
            raise ValueError(f"obs_mode must be 'rgb' or 'proprio', got {obs_mode!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.suite: Suite = suite if isinstance(suite, Suite) else get_suite(suite)
        self.fixed_task = None if task is None else self.suite.task_index(task)
        self.camera_size, self.obs_mode, self.robot_mesh = camera_size, obs_mode, robot_mesh
        self.render_mode, self.tessellation = render_mode, tessellation
        self.cameras = check_cameras(cameras)
        self.variant = variants.parse_variant(variant)
        self.active_variant = self.variant
        self.looks: variants.SceneLooks | None = None
        self._distractors: str | None = None  # distractor level of the loaded scene
        self._base_states: dict[int, np.ndarray] = {}  # fixed states of the base scenes
        self.action_space = spaces.Box(-1.0, 1.0, (7,), dtype=np.float32)
        obs = {"proprio": spaces.Box(PROPRIO_LOW, -PROPRIO_LOW, dtype=np.float32)}
        if obs_mode == "rgb":
            img = spaces.Box(0, 255, (camera_size, camera_size, 3), dtype=np.uint8)
            obs = {**{f"{cam}_rgb": img for cam in self.cameras}, **obs}
        self.observation_space = spaces.Dict(obs)
        self.scene: BDDLScene | None = None
        self.renderer: SceneRenderer | None = None
        self._skip_images = False
        self._last_images: dict[str, np.ndarray] = {}
        self._instruction: str | None = None  # the language factor's, for this episode
        self._pixel_noise: PixelNoise | None = None  # the sensor_noise factor's
        self.task_index: int | None = None
        self.init_state: int | None = None
        if self.fixed_task is not None:
            self._load_task(self.fixed_task, self.variant.level("distractors"))

    # ----------------------------------------------------------------- tasks
    @property
    def instruction(self) -> str:
        if self.scene is None:
            return ""
        return self._instruction or self.scene.task.language

    def _load_task(self, index: int, distractors: str | None = None) -> None:
        if self.task_index == index and self._distractors == distractors:
            return
        self._close_scene()
        task = load_bddl(self.suite.task_files[index])
        if self.suite.files and not self._cached_init_states_fresh(task, index):
            self._generate_init_states(task, index)
        if distractors is not None and index not in self._base_states:
            base = BDDLScene(task)  # the fixed states belong to the scene without distractors
            try:
                self._base_states[index] = load_init_states(
                    self.suite.init_states_file(index), base, self.suite.init_states_fix(index))
            finally:
                base.close()
        self.scene = BDDLScene(task if distractors is None
                               else with_distractors(task, distractors))
        if distractors is None:
            self._base_states[index] = load_init_states(self.suite.init_states_file(index),
                                                        self.scene,
                                                        self.suite.init_states_fix(index))
        self.init_states = self._base_states[index]
        self.looks = variants.SceneLooks(self.scene)
        self._distractors = distractors
        if len(self.init_states) != self.suite.init_states_per_task:
            raise ValueError(f"{self.suite.init_states_file(index)} holds {len(self.init_states)} "
                             f"states, suite {self.suite.name} expects "
                             f"{self.suite.init_states_per_task}; "
                             f"{self.suite.init_states_fix(index)}")
        self.metrics = EpisodeMetrics(self.scene, self.suite.success_at_final_step,
                                      self.suite.contact_exempt)
        self.task_index = index

    def _cached_init_states_fresh(self, task, index: int) -> bool:
        """A loose file's states are a cache: remade when missing, or stale (made for
        another model, e.g. by an older version of the objects)."""
        path = self.suite.init_states_file(index)
        if not path.exists():
            return False
        scene = BDDLScene(task)
        try:
            load_init_states(path, scene, fix="remaking it")
            return True
        except ValueError as exc:
            logger.warning("%s", exc)
            return False
        finally:
            scene.close()

    def _generate_init_states(self, task, index: int) -> None:
        """Fixed initial states for a loose BDDL file, made once and cached."""
        path = self.suite.init_states_file(index)
        logger.info("generating %d initial states for %s into %s",
                    self.suite.init_states_per_task, task.path, path)
        path.parent.mkdir(parents=True, exist_ok=True)
        scene = BDDLScene(task)
        try:
            states, _ = generate_init_states(scene, self.suite.init_states_per_task, seed=0)
            save_init_states(path, states, scene, seed=0)
        finally:
            scene.close()

    def _renderer(self) -> SceneRenderer:
        # The GL context is made on first use, not in __init__: a process that forks
        # workers (gymnasium's AsyncVectorEnv builds one env to read its spaces) must not
        # hold an EGL context, or the forked children hang.
        if self.renderer is None:
            with self.looks.unapplied():  # the renderer's model edits become the base look
                self.renderer = SceneRenderer(self.scene.mj_model, self.scene.mj_data,
                                              self.camera_size, self.camera_size,
                                              self.robot_mesh, tessellation=self.tessellation)
        return self.renderer

    def _camera_names(self) -> list[str]:
        return [CAMERAS[cam] for cam in self.cameras]

    def _render(self, camera: str) -> np.ndarray:
        return self._renderer().render(CAMERAS[camera])

    # ----------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"task", "init_state", "variant"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; "
                             "valid: task, init_state, variant")
        variant = (variants.parse_variant(options["variant"]) if "variant" in options
                   else self.variant)
        if "task" in options:
            index = self.suite.task_index(options["task"])
            if self.fixed_task is not None and index != self.fixed_task:
                raise ValueError(f"this env is fixed to task {self.fixed_task}; got task {index}")
        elif self.fixed_task is not None:
            index = self.fixed_task
        else:
            index = int(self.np_random.integers(len(self.suite.task_files)))
        state = options.get("init_state")
        n_states = self.suite.init_states_per_task
        if state is None:
            state = int(self.np_random.integers(n_states))
        if isinstance(state, bool) or not (isinstance(state, (int, np.integer))
                                           and 0 <= state < n_states):
            raise ValueError(f"init_state must be an int in 0..{n_states - 1}, got {state!r}")
        self._load_task(index, variant.level("distractors"))
        self.scene.reset()
        if variant.level("distractors") is None:
            self.scene.sim.set_state_from_flattened(self.init_states[int(state)])
        else:
            place_distractors_on(self.scene, self.init_states[int(state)],
                                          (index, int(state)))
        self.scene.sim.forward()
        episode = (index, int(state))
        if variant.levels("start"):
            perturb_start(self.scene, variant.levels("start"), episode,
                          check_init_facts=not self.suite.episode_grid)
        self.looks.apply(variant, episode)
        self._episode_variant(variant, episode)
        self.active_variant = variant
        self.init_state = int(state)
        self.metrics.reset()
        self._warnings = self._warning_counts()
        return self._observation(), self._info(success=False)

    def _episode_variant(self, variant: variants.Variant, episode: tuple[int, int]) -> None:
        """The language factor's instruction and the sensor_noise factor's pixel noise."""
        index = episode[0]
        self._instruction, self._pixel_noise = None, None
        for _, _, level in variant.levels("reword"):
            self._instruction = reworded(self.scene.task.language, level.reword,
                                         self.suite.task_files[index],
                                         self.suite.task_names[index])
        for factor, name, level in variant.levels("sensor"):
            self._pixel_noise = PixelNoise(level.sensor.pixel_sigma, variants.episode_rng(
                episode, factor, name, "pixels"))

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (7,):
            raise ValueError(f"action must have shape (7,), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action.tolist()}")
        if self.scene is None:
            raise RuntimeError("call reset() before step()")
        draw = self.obs_mode == "rgb" and not self._skip_images
        stale = self.obs_mode == "rgb" and self._skip_images
        self._skip_images = False
        self.scene.step(np.clip(action, -1.0, 1.0))
        # robosuite leaves positions one physics substep behind its state: bring them up to
        # date, so observations, success and re-rendered dataset frames describe one instant
        mujoco.mj_forward(self.scene.mj_model, self.scene.mj_data)
        if draw:  # llvmpipe rasterises while the checks below run
            self._renderer().draw(self._camera_names())
        failure = self._instability()
        if failure is None:
            self.metrics.update()
        success = failure is None and self.metrics.success()
        info = self._info(success=success)
        if stale:
            info["images_stale"] = True
        if failure is not None:
            info["failure_reason"] = failure
            logger.warning("episode ended by simulator instability: %s", failure)
        # SimplerEnv's protocol reads success at the final step: no termination on success
        done = failure is not None or (success and not self.suite.success_at_final_step)
        obs = ({"proprio": self.proprio(), **self._last_images} if stale
               else self._observation(drawn=True))
        return obs, float(success), done, False, info

    def skip_images_next_step(self) -> None:
        """The next ``step`` draws nothing and repeats the last frames (``images_stale``)."""
        self._skip_images = True

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self._render("agentview")

    def close(self):
        self._close_scene()

    # ----------------------------------------------------------------- helpers
    def _close_scene(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
        if self.scene is not None:
            self.scene.close()
            self.scene = None
        self.task_index = None

    def _observation(self, drawn: bool = False) -> dict[str, np.ndarray]:
        obs = {"proprio": self.proprio()}
        if self.obs_mode == "rgb":
            renderer = self._renderer()
            images = (renderer.read() if drawn else
                      renderer.render_many(self._camera_names()))
            if self._pixel_noise is not None:
                images = [self._pixel_noise(image) for image in images]
            self._last_images = dict(zip((f"{cam}_rgb" for cam in self.cameras), images,
                                         strict=True))
            obs.update(self._last_images)
        return obs

    def proprio(self) -> np.ndarray:
        robot, data = self.scene.robots[0], self.scene.mj_data
        site = robot.eef_site_id["right"]
        axis_angle = Rotation.from_matrix(data.site_xmat[site].reshape(3, 3)).as_rotvec()
        fingers = data.qpos[robot._ref_gripper_joint_pos_indexes["right"]]
        return np.concatenate([data.site_xpos[site], axis_angle, fingers]).astype(np.float32)

    def _info(self, success: bool) -> dict[str, Any]:
        return {"instruction": self.instruction, "task": self.suite.task_names[self.task_index],
                "task_index": self.task_index, "init_state": self.init_state,
                "is_success": bool(success), "success": bool(success),
                "grasp": bool(self.metrics.grasped), "variant": str(self.active_variant)}

    def _warning_counts(self) -> list[int]:
        return [int(self.scene.mj_data.warning[w].number) for w in BAD_SIM_WARNINGS]

    def _instability(self) -> str | None:
        data = self.scene.mj_data
        if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
            return "NaN or inf in qpos/qvel"
        counts = self._warning_counts()
        for w, before, now in zip(BAD_SIM_WARNINGS, self._warnings, counts, strict=True):
            if now > before:
                return f"MuJoCo warning {w.name}"
        return None


def make_init_states(suite: Suite, tasks: list[int]) -> None:
    """Generate (and cache) the fixed initial states of a loose-file suite's ``tasks`` that
    are missing or stale, as the env would on first use."""
    from tqdm import tqdm

    for task in tqdm(tasks, desc=f"initial states ({suite.init_states_per_task} per task)",
                     unit="task", disable=len(tasks) < 2):
        TaskSuiteEnv(suite, task=task, obs_mode="proprio").close()


def from_bddl_folder(suite: str, **kwargs) -> TaskSuiteEnv:
    """``FlowVLA/BDDLSuite-v0``: a suite over a folder of BDDL files (``suites.folder_suite``;
    ``suite`` is the folder's path or ``bddl:<path>[@<states>]``), one task per file."""
    resolved = get_suite(suite)
    if not resolved.files:
        raise ValueError(f"FlowVLA/BDDLSuite-v0 takes a folder of .bddl files, got suite "
                         f"{suite!r}; for {suite!r} use gym.make({resolved.env_id!r})")
    return TaskSuiteEnv(resolved, **kwargs)


def from_bddl(bddl_file: str, init_states: int = INIT_STATES_PER_TASK,
              max_episode_steps: int = 600, **kwargs) -> TaskSuiteEnv:
    """``FlowVLA/FromBDDL-v0``: an env over any BDDL file (LIBERO's own included), built from
    our stand-in objects; its fixed initial states are generated on first use and cached."""
    return TaskSuiteEnv(bddl_file_suite(bddl_file, max_episode_steps, init_states), task=0,
                        **kwargs)
