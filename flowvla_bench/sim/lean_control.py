"""robosuite's OSC_POSE + gripper control substep, the same arithmetic with less Python.

robosuite runs its controller stack on every physics substep (25 per 20 Hz step). Most of
that time is Python glue: site names looked up again on every call, ``action_limits``
rebuilt three times per substep, Jacobians computed twice, dictionaries walked. Between
two policy steps the goal does not change, so ``LeanArmControl.substep`` replays exactly
what robosuite computes on every substep (``FixedBaseRobot.control`` ->
``CompositeController.run_controller`` -> ``OperationalSpaceController.run_controller``
and ``SimpleGripController.run_controller``), with ids looked up once and what depends only
on the goal and the welded base computed once per policy step (``new_goal``): the same
numpy and numba calls on arrays of the same shapes and memory layouts (numba's BLAS sums
in another order for another layout), in the same order, so the torques and every later
state are bit-identical (``tests/test_render_paths.py`` checks it).
A policy step sets its new goal through robosuite's own controllers (``set_goal``), then
runs ``control`` on what they stored, as robosuite's ``run_controller`` does there.

Only the configuration this was written against is accelerated (``LeanArmControl.supports``);
any other falls back to robosuite's own path.
"""

from __future__ import annotations

import mujoco
import numpy as np
from robosuite.controllers.parts.arm.osc import OperationalSpaceController
from robosuite.controllers.parts.gripper.simple_grip import SimpleGripController
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices, orientation_error


class LeanArmControl:
    """The non-policy substeps of one fixed-base arm with OSC (fixed impedance, delta
    input in the base frame, no interpolators) and a simple gripper."""

    def __init__(self, env):
        robot = env.robots[0]
        self.robot = robot
        self.osc = robot.part_controllers["right"]
        self.grip = robot.part_controllers["right_gripper"]
        self.m, self.d = env.sim.model._model, env.sim.data._data
        osc, grip = self.osc, self.grip
        self.ref_id = env.sim.model.site_name2id(osc.ref_name)
        self.center_id = env.sim.model.site_name2id(f"{osc.naming_prefix}{osc.part_name}_center")
        self.nv = self.m.nv
        # robosuite indexes with lists; a slice over the same range copies the same values
        self.qpos_index, self.qvel_index = _as_slice(osc.qpos_index), _as_slice(osc.qvel_index)
        self.grip_qpos, self.grip_qvel = _as_slice(grip.qpos_index), _as_slice(grip.qvel_index)
        self.jacp, self.jacr = np.zeros((3, self.nv)), np.zeros((3, self.nv))
        self.full_mass = np.zeros((self.nv, self.nv))
        ctrl_range = np.stack([grip.actuator_min, grip.actuator_max], axis=-1)
        self.grip_bias = 0.5 * (ctrl_range[:, 1] + ctrl_range[:, 0])
        self.grip_weight = 0.5 * (ctrl_range[:, 1] - ctrl_range[:, 0])
        ctrlrange = self.m.actuator_ctrlrange
        self.parts = []  # (controller, actuator indexes, low, high) in robosuite's order
        for name, controller in robot.composite_controller.part_controllers.items():
            if robot._enabled_parts.get(name, False):
                idx = robot._ref_actuators_indexes_dict[name]
                self.parts.append((controller, _as_slice(idx), ctrlrange[idx, 0],
                                   ctrlrange[idx, 1]))

    def serves(self, env) -> bool:
        """Still bound to ``env``'s current controllers and simulator data."""
        return (self.osc is env.robots[0].part_controllers.get("right")
                and self.grip is env.robots[0].part_controllers.get("right_gripper")
                and self.d is env.sim.data._data)

    @staticmethod
    def supports(env) -> bool:
        if len(env.robots) != 1 or not env.lite_physics:
            return False
        robot = env.robots[0]
        parts = robot.composite_controller.part_controllers
        if set(parts) != {"right", "right_gripper"}:
            return False
        osc, grip = parts["right"], parts["right_gripper"]
        m = env.sim.model._model
        center = env.sim.model.site_name2id(f"{osc.naming_prefix}{osc.part_name}_center")
        return (type(osc) is OperationalSpaceController and type(grip) is SimpleGripController
                and type(robot.composite_controller).__name__ == "CompositeController"
                and type(robot).__name__ == "FixedBaseRobot"
                and m.body_weldid[m.site_bodyid[center]] == 0  # the base is welded to the world
                and osc.impedance_mode == "fixed" and osc.input_type == "delta"
                and osc.input_ref_frame == "base" and osc.interpolator_pos is None
                and osc.interpolator_ori is None and osc.num_ref_sites == 1
                and osc.lite_physics and grip.interpolator is None and grip.use_action_scaling
                and grip.goal_qvel is not None)

    def set_goal(self, action: np.ndarray) -> None:
        """A policy step: its new goal, as ``FixedBaseRobot.control`` sets it (its
        ``CompositeController.update_state`` and ``set_goal``), ``new_goal``, and its
        control (``control``, on what ``set_goal`` stored). Left out: the proprioceptive
        history ``control`` keeps (``recent_qpos``, ``recent_ee_pose``, ...), which only
        robosuite's observables read (``robosuite_observables=True`` keeps robosuite's
        whole path)."""
        composite = self.robot.composite_controller
        composite.update_state()
        composite.set_goal(action)
        self.new_goal()
        # set_goal ran OperationalSpaceController.update, so robosuite's run_controller
        # reuses what it stored (on the first step after a reset: what the controller
        # computed when it was made); so does this step's control
        self.control()

    def new_goal(self) -> None:
        """After a policy step's ``set_goal``: what stays fixed until the next one.

        The base is welded to the world, so its frame has the same bits on every substep
        and its velocity is exactly zero; the goal changes only at policy steps. Everything
        below is what robosuite recomputes on each substep from those unchanged inputs.
        """
        d, osc = self.d, self.osc
        # CompositeController.update_state (run twice per substep by robosuite, same values)
        origin_pos = d.site_xpos[self.center_id].copy()
        origin_ori = d.site_xmat[self.center_id].reshape([3, 3]).copy()
        osc.origin_pos, osc.origin_ori = origin_pos, origin_ori
        # OperationalSpaceController.run_controller, input_ref_frame "base"
        self.desired_world_pos = origin_pos + np.dot(origin_ori, osc.goal_pos)
        self.desired_world_ori = np.dot(origin_ori, osc.goal_ori)
        self.kp_pos, self.kp_ori = osc.kp[0:3], osc.kp[3:6]
        self.kd_pos, self.kd_ori = osc.kd[0:3], osc.kd[3:6]
        # SimpleGripController.run_controller: a function of its goal alone
        self.grip_vels = self.grip_bias + self.grip_weight * np.array(self.grip.goal_qvel)

    def substep(self) -> None:
        """One non-policy control substep: writes ``ctrl`` (and the controllers' state)."""
        self.update()
        self.control()

    def update(self) -> None:
        """OperationalSpaceController.update, into the controller's own arrays."""
        d, m, osc = self.d, self.m, self.osc
        # OperationalSpaceController.update (new_update is set after every run); copies
        # that robosuite makes and never writes through are left out (same values)
        ref, jacp, jacr = self.ref_id, self.jacp, self.jacr
        mujoco.mj_jacSite(m, d, jacp, jacr, ref)
        qvel = d.qvel
        osc.ref_pos[:] = d.site_xpos[ref]
        osc.ref_ori_mat[:, :] = d.site_xmat[ref].reshape([3, 3])
        osc.ref_pos_vel[:] = np.dot(jacp, qvel)
        osc.ref_ori_vel[:] = np.dot(jacr, qvel)
        arm = self.qvel_index
        osc.J_pos[:, :] = jacp[:, arm]
        osc.J_ori[:, :] = jacr[:, arm]
        osc.J_full[:3] = osc.J_pos
        osc.J_full[3:] = osc.J_ori
        osc.joint_pos = d.qpos[self.qpos_index].copy()
        osc.joint_vel = qvel[arm].copy()
        mujoco.mj_fullM(m, self.full_mass, d.qM)
        # robosuite's m[idx, :][:, idx] comes out Fortran-ordered, and numba's BLAS calls
        # sum in another order for another layout: keep the layout, not just the values
        osc.mass_matrix = self.full_mass[arm][:, arm].copy(order="F")
        # SimpleGripController.update
        self.grip.joint_pos = d.qpos[self.grip_qpos].copy()
        self.grip.joint_vel = qvel[self.grip_qvel].copy()

    def control(self) -> None:
        """OperationalSpaceController.run_controller on the controller's stored state, then
        the gripper's and FixedBaseRobot.control's writes to ``ctrl``."""
        d, osc = self.d, self.osc
        # OperationalSpaceController.run_controller. The base's velocity is exactly zero, and
        # -(v - 0.0) has the bits of -v
        ori_error = orientation_error(self.desired_world_ori, osc.ref_ori_mat)
        position_error = self.desired_world_pos - osc.ref_pos
        desired_force = np.multiply(position_error, self.kp_pos) + \
            np.multiply(-osc.ref_pos_vel, self.kd_pos)
        desired_torque = np.multiply(ori_error, self.kp_ori) + \
            np.multiply(-osc.ref_ori_vel, self.kd_ori)
        lambda_full, lambda_pos, lambda_ori, nullspace_matrix = opspace_matrices(
            osc.mass_matrix, osc.J_full, osc.J_pos, osc.J_ori)
        if osc.uncoupling:
            decoupled_wrench = np.concatenate([np.dot(lambda_pos, desired_force),
                                               np.dot(lambda_ori, desired_torque)])
        else:
            decoupled_wrench = np.dot(lambda_full, np.concatenate([desired_force, desired_torque]))
        torques = np.dot(osc.J_full.T, decoupled_wrench) + d.qfrc_bias[self.qvel_index]
        torques += nullspace_torques(osc.mass_matrix, nullspace_matrix, osc.initial_joint,
                                     osc.joint_pos, osc.joint_vel)
        osc.torques = torques
        osc.new_update = True
        self.grip.vels = self.grip_vels
        # FixedBaseRobot.control: each enabled part's action, clipped to its ctrlrange
        # (the clip ufunc itself: np.clip's arithmetic without its Python wrapper)
        for controller, idx, low, high in self.parts:
            d.ctrl[idx] = _clip(torques if controller is osc else self.grip_vels, low, high)


_clip = np.core.umath.clip


def _as_slice(index) -> slice | list:
    """A slice over ``index`` where it is a run of consecutive integers, else ``index``."""
    index = [int(i) for i in index]
    if index and index == list(range(index[0], index[0] + len(index))):
        return slice(index[0], index[0] + len(index))
    return index
