"""Meta-World 3 (v3 tasks) behind the same interface as the LIBERO-style suites.

Observations are the same dict: ``agentview_rgb`` (Meta-World's ``corner`` camera),
``eye_in_hand_rgb`` (its ``gripperPOV`` camera, mounted on the hand and looking down between
the fingers) and ``proprio`` (tool-centre position, hand axis-angle, the two finger joints).
Meta-World's corner cameras are rolled 180 degrees (their up axis points down), so their
images are rotated by 180 degrees, which makes them upright without mirroring them.
Shadows and MSAA are off. The action is Meta-World's own: ``Box(-1, 1, (4,))``, i.e. dx,
dy, dz (1 cm per unit) and the gripper (-1 open, +1 close).

Fixed initial states work as in the other suites: ``init_state`` ``j`` of a task is the
object and goal placement Meta-World samples from a generator seeded by (task, ``j``), 50
per task, so ``reset(seed=s)`` with the same ``s`` gives the same episode. Success is
Meta-World's ``info["success"]``; episodes terminate on it. The reward is that success
(0/1); Meta-World's shaped reward is ``info["dense_reward"]``.
"""

from __future__ import annotations

import logging
import weakref
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from flowvla_bench.envs.cameras import CAMERA_NAMES, check_camera_size, check_cameras

logger = logging.getLogger(__name__)

MAX_EPISODE_STEPS = 500  # Meta-World's max_path_length
INIT_STATES_PER_TASK = 50
SEED_NAMESPACE = 0x4D57  # keeps our init-state generators apart from other seeds
CAMERAS = {"agentview": "corner", "eye_in_hand": "gripperPOV"}
# tcp pos (3, m), hand axis-angle (3), finger joints r_close, l_close (2)
PROPRIO_LOW = np.array([-3.0] * 3 + [-3.2] * 3 + [-0.05] * 2, dtype=np.float32)

# Meta-World v3 task name (without "-v3") -> language instruction.
TASKS: dict[str, str] = {
    "assembly": "pick up the nut and place it onto the peg",
    "basketball": "pick up the basketball and dunk it into the hoop",
    "bin-picking": "pick up the puck from the left bin and place it into the right bin",
    "box-close": "pick up the lid and close the box with it",
    "button-press-topdown": "press the button from the top",
    "button-press-topdown-wall": "reach over the wall and press the button from the top",
    "button-press": "press the button",
    "button-press-wall": "reach past the wall and press the button",
    "coffee-button": "push the button on the coffee machine",
    "coffee-pull": "pull the mug away from the coffee machine",
    "coffee-push": "push the mug under the coffee machine",
    "dial-turn": "turn the dial",
    "disassemble": "pick the nut up and off the peg",
    "door-close": "close the door",
    "door-lock": "lock the door by turning the lock",
    "door-open": "open the door",
    "door-unlock": "unlock the door by turning the lock",
    "hand-insert": "insert the gripper into the hole",
    "drawer-close": "push the drawer closed",
    "drawer-open": "pull the drawer open",
    "faucet-open": "turn the faucet handle to open the faucet",
    "faucet-close": "turn the faucet handle to close the faucet",
    "hammer": "pick up the hammer and hammer the nail into the wall",
    "handle-press-side": "press the handle down from the side",
    "handle-press": "press the handle down",
    "handle-pull-side": "pull the handle up from the side",
    "handle-pull": "pull the handle up",
    "lever-pull": "pull the lever up",
    "pick-place-wall": "pick up the puck, lift it over the wall and place it at the goal",
    "pick-out-of-hole": "pick the peg out of the hole",
    "pick-place": "pick up the puck and place it at the goal",
    "plate-slide": "slide the plate into the cabinet",
    "plate-slide-side": "slide the plate sideways into the cabinet",
    "plate-slide-back": "slide the plate back out of the cabinet",
    "plate-slide-back-side": "slide the plate sideways out of the cabinet",
    "peg-insert-side": "pick up the peg and insert it sideways into the hole",
    "peg-unplug-side": "pull the peg sideways out of the socket",
    "soccer": "push the soccer ball into the goal",
    "stick-push": "grasp the stick and push the box to the goal with it",
    "stick-pull": "grasp the stick and pull the box to the goal with it",
    "push": "push the puck to the goal",
    "push-wall": "push the puck around the wall to the goal",
    "push-back": "pull the puck back to the goal",
    "reach": "reach the goal position",
    "reach-wall": "reach over the wall to the goal position",
    "shelf-place": "pick up the puck and place it on the shelf",
    "sweep-into": "sweep the puck into the hole",
    "sweep": "sweep the puck off the table",
    "window-open": "slide the window open",
    "window-close": "slide the window closed",
}
MT10_TASKS = ("reach", "push", "pick-place", "door-open", "drawer-open", "drawer-close",
              "button-press-topdown", "peg-insert-side", "window-open", "window-close")
TASK_SETS = {"mt10": MT10_TASKS, "mt50": tuple(TASKS)}


def metaworld_id(task: str) -> str:
    """``"pick-place"`` -> ``"FlowVLA/MetaWorld-PickPlace-v0"``."""
    return f"FlowVLA/MetaWorld-{''.join(w.capitalize() for w in task.split('-'))}-v0"


def _task_name(task: str) -> str:
    name = task.removesuffix("-v3")
    if name not in TASKS:
        raise ValueError(f"unknown Meta-World task {task!r}; valid tasks: {', '.join(TASKS)}")
    return name


class _Renderer:
    """``mujoco.Renderer`` with shadows, MSAA and reflections off; images upright."""

    def __init__(self, model, data, size: int):
        from flowvla_bench.sim import gl_contexts
        from flowvla_bench.sim.rendering import make_fast

        make_fast(model)
        self.data = data
        self._renderer = gl_contexts.new_context(model, size, size)
        self._finalizer = weakref.finalize(self, gl_contexts.free, [self._renderer])
        # A camera whose up axis points down renders upside down: rotate its image 180 deg.
        self._rolled = {name: bool(data.cam(name).xmat.reshape(3, 3)[2, 1] < 0)
                        for name in CAMERAS.values()}

    def render(self, camera: str) -> np.ndarray:
        import mujoco

        self._renderer.update_scene(self.data, camera=camera)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        image = self._renderer.render()
        return np.ascontiguousarray(image[::-1, ::-1] if self._rolled[camera] else image)

    def close(self) -> None:
        self._finalizer()


class MetaWorldEnv(gym.Env):
    """Meta-World v3 tasks with language instructions and the benchmark's observation dict.

    Args:
        tasks: ``"mt10"``, ``"mt50"`` (all 50 v3 tasks) or a list of task names.
        task: fix one task of ``tasks`` (name, with or without ``-v3``, or index).
        camera_size: height and width of both camera images.
        obs_mode: ``"rgb"`` (images and proprio) or ``"proprio"`` (no rendering).
        render_mode: ``None`` or ``"rgb_array"`` (the agentview image).
        cameras: the cameras an ``rgb`` observation holds, as in ``TaskSuiteEnv``.

    ``reset(options={"task": i or name, "init_state": j})`` as in ``TaskSuiteEnv``.
    ``state_obs`` is Meta-World's own 39-number observation (goal included), which its
    scripted policies read.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 80}

    def __init__(self, tasks: str | list[str] | tuple[str, ...] = "mt10",
                 task: int | str | None = None, camera_size: int = 128, obs_mode: str = "rgb",
                 render_mode: str | None = None, cameras: tuple[str, ...] = CAMERA_NAMES):
        self.cameras = check_cameras(cameras)
        check_camera_size(camera_size)
        if obs_mode not in ("rgb", "proprio"):
            raise ValueError(f"obs_mode must be 'rgb' or 'proprio', got {obs_mode!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if isinstance(tasks, str):
            if tasks not in TASK_SETS:
                raise ValueError(f"unknown task set {tasks!r}; valid: {', '.join(TASK_SETS)} "
                                 "or a list of task names")
            tasks = TASK_SETS[tasks]
        self.task_names = [_task_name(t) for t in tasks]
        self.fixed_task = None if task is None else self.task_index_of(task)
        self.camera_size, self.obs_mode, self.render_mode = camera_size, obs_mode, render_mode
        self.action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        obs = {"proprio": spaces.Box(PROPRIO_LOW, -PROPRIO_LOW, dtype=np.float32)}
        if obs_mode == "rgb":
            img = spaces.Box(0, 255, (camera_size, camera_size, 3), dtype=np.uint8)
            obs = {**{f"{cam}_rgb": img for cam in self.cameras}, **obs}
        self.observation_space = spaces.Dict(obs)
        self.mw_env = None
        self.renderer: _Renderer | None = None
        self.task_index: int | None = None
        self.init_state: int | None = None
        self.state_obs: np.ndarray | None = None

    # ----------------------------------------------------------------- tasks
    def task_index_of(self, task: int | str) -> int:
        n = len(self.task_names)
        if isinstance(task, (int, np.integer)) and not isinstance(task, bool):
            if not 0 <= task < n:
                raise ValueError(f"task index {task} out of range: valid 0..{n - 1}")
            return int(task)
        name = _task_name(task) if isinstance(task, str) else None
        if name not in self.task_names:
            raise ValueError(f"task {task!r} is not in this env; valid tasks: "
                             f"{', '.join(self.task_names)}")
        return self.task_names.index(name)

    @property
    def task(self) -> str:
        return self.task_names[self.task_index] if self.task_index is not None else ""

    @property
    def instruction(self) -> str:
        return TASKS[self.task] if self.task_index is not None else ""

    def _load_task(self, index: int) -> None:
        if self.task_index == index:
            return
        self._close_task()
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS

        env = ALL_V3_ENVIRONMENTS[f"{self.task_names[index]}-v3"]()
        # As Meta-World's goal-observable envs: the goal is in the state the policies read,
        # and each reset samples placements from env.np_random, which reset() seeds.
        env._partially_observable = False
        del env.sawyer_observation_space  # a cached property that depends on the flag
        env._set_task_called = True
        env._freeze_rand_vec = False
        env.seeded_rand_vec = True
        self.mw_env, self.task_index = env, index

    # ----------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        import mujoco

        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"task", "init_state"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; valid: task, init_state")
        if "task" in options:
            index = self.task_index_of(options["task"])
            if self.fixed_task is not None and index != self.fixed_task:
                raise ValueError(f"this env is fixed to task {self.fixed_task}; got task {index}")
        elif self.fixed_task is not None:
            index = self.fixed_task
        else:
            index = int(self.np_random.integers(len(self.task_names)))
        state = options.get("init_state")
        if state is None:
            state = int(self.np_random.integers(INIT_STATES_PER_TASK))
        if isinstance(state, bool) or not (isinstance(state, (int, np.integer))
                                           and 0 <= state < INIT_STATES_PER_TASK):
            raise ValueError(f"init_state must be an int in 0..{INIT_STATES_PER_TASK - 1}, "
                             f"got {state!r}")
        self._load_task(index)
        env = self.mw_env
        # Placement depends only on (task, init_state): the task's index among all 50.
        env.np_random = np.random.Generator(np.random.PCG64(
            [SEED_NAMESPACE, list(TASKS).index(self.task), int(state)]))
        mujoco.mj_resetData(env.model, env.data)  # no solver warm start left from before
        self.state_obs, _ = env.reset()
        self.init_state = int(state)
        return self._observation(), self._info(success=False)

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (4,):
            raise ValueError(f"action must have shape (4,) (dx, dy, dz, gripper), "
                             f"got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action.tolist()}")
        if self.mw_env is None or self.state_obs is None:
            raise RuntimeError("call reset() before step()")
        obs, dense, _, truncated, mw_info = self.mw_env.step(np.clip(action, -1.0, 1.0))
        self.state_obs = obs
        failure = "MuJoCo simulation error" if self.mw_env._did_see_sim_exception else None
        success = failure is None and bool(mw_info["success"])
        info = self._info(success=success)
        info["dense_reward"] = float(dense)
        if failure is not None:
            info["failure_reason"] = failure
            logger.warning("episode ended by simulator instability: %s", failure)
        return (self._observation(), float(success), bool(success or failure), bool(truncated),
                info)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self._render("agentview")

    def close(self):
        self._close_task()

    # ----------------------------------------------------------------- helpers
    def _close_task(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
        if self.mw_env is not None:
            self.mw_env.close()  # frees its GL context, or EGL prints a traceback at exit
            self.mw_env = None
        self.task_index = None
        self.state_obs = None

    def _render(self, camera: str) -> np.ndarray:
        if self.renderer is None:  # made on first use: forked workers must not inherit it
            self.renderer = _Renderer(self.mw_env.model, self.mw_env.data, self.camera_size)
        return self.renderer.render(CAMERAS[camera])

    def _observation(self) -> dict[str, np.ndarray]:
        obs = {"proprio": self.proprio()}
        if self.obs_mode == "rgb":
            obs.update({f"{cam}_rgb": self._render(cam) for cam in self.cameras})
        return obs

    def proprio(self) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        data = self.mw_env.data
        w, x, y, z = data.body("hand").xquat
        axis_angle = Rotation.from_quat([x, y, z, w]).as_rotvec()
        fingers = [data.joint("r_close").qpos[0], data.joint("l_close").qpos[0]]
        return np.concatenate([self.mw_env.tcp_center, axis_angle, fingers]).astype(np.float32)

    def _info(self, success: bool) -> dict[str, Any]:
        return {"instruction": self.instruction, "task": self.task, "task_index": self.task_index,
                "init_state": self.init_state, "is_success": bool(success),
                "success": bool(success)}
