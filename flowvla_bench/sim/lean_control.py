"""robosuite's OSC_POSE + gripper control substep, the same arithmetic with less Python.

robosuite runs its controller stack on every physics substep (25 per 20 Hz step). Most of
that time is Python glue: site names looked up again on every call, ``action_limits``
rebuilt three times per substep, Jacobians computed twice, dictionaries walked. Between
two policy steps the goal does not change, so ``LeanArmControl.substep`` replays exactly
what robosuite computes on those substeps (``FixedBaseRobot.control`` ->
``CompositeController.run_controller`` -> ``OperationalSpaceController.run_controller``
and ``SimpleGripController.run_controller``), with ids looked up once: the same numpy and
numba calls on arrays of the same shapes and layouts, in the same order, so the torques
and every later state are bit-identical (``tests/test_render_paths.py`` checks it).
Policy steps (a new goal) still go through robosuite itself.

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
        osc = self.osc
        self.ref_id = env.sim.model.site_name2id(osc.ref_name)
        self.center_id = env.sim.model.site_name2id(f"{osc.naming_prefix}{osc.part_name}_center")
        self.nv = self.m.nv
        self.qpos_index, self.qvel_index = osc.qpos_index, osc.qvel_index
        grip = self.grip
        ctrl_range = np.stack([grip.actuator_min, grip.actuator_max], axis=-1)
        self.grip_bias = 0.5 * (ctrl_range[:, 1] + ctrl_range[:, 0])
        self.grip_weight = 0.5 * (ctrl_range[:, 1] - ctrl_range[:, 0])
        ctrlrange = self.m.actuator_ctrlrange
        self.parts = []  # (controller, actuator indexes, low, high) in robosuite's order
        for name, controller in robot.composite_controller.part_controllers.items():
            if robot._enabled_parts.get(name, False):
                idx = robot._ref_actuators_indexes_dict[name]
                self.parts.append((controller, idx, ctrlrange[idx, 0], ctrlrange[idx, 1]))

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
        return (type(osc) is OperationalSpaceController and type(grip) is SimpleGripController
                and type(robot.composite_controller).__name__ == "CompositeController"
                and type(robot).__name__ == "FixedBaseRobot"
                and osc.impedance_mode == "fixed" and osc.input_type == "delta"
                and osc.input_ref_frame == "base" and osc.interpolator_pos is None
                and osc.interpolator_ori is None and osc.num_ref_sites == 1
                and osc.lite_physics and grip.interpolator is None and grip.use_action_scaling
                and grip.goal_qvel is not None)

    def _jac_vel(self, site: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(jacp, jacr, xvelp, xvelr) of a site, as robosuite's ``get_site_*`` give them."""
        jacp = np.zeros((3, self.nv))
        jacr = np.zeros((3, self.nv))
        mujoco.mj_jacSite(self.m, self.d, jacp, jacr, site)
        qvel = self.d.qvel
        return jacp, jacr, np.dot(jacp, qvel), np.dot(jacr, qvel)

    def substep(self) -> None:
        """One non-policy control substep: writes ``ctrl`` (and the controllers' state)."""
        d, osc = self.d, self.osc
        # CompositeController.update_state (run twice by robosuite, with the same values)
        origin_pos = d.site_xpos[self.center_id].copy()
        origin_ori = d.site_xmat[self.center_id].reshape([3, 3]).copy()
        osc.origin_pos, osc.origin_ori = origin_pos, origin_ori
        # OperationalSpaceController.update (new_update is set after every run); copies
        # that robosuite makes and never writes through are left out (same values)
        ref = self.ref_id
        jacp, jacr, xvelp, xvelr = self._jac_vel(ref)
        osc.ref_pos[:] = d.site_xpos[ref]
        osc.ref_ori_mat[:, :] = d.site_xmat[ref].reshape([3, 3])
        osc.ref_pos_vel[:] = xvelp
        osc.ref_ori_vel[:] = xvelr
        osc.J_pos[:, :] = jacp[:, self.qvel_index]
        osc.J_ori[:, :] = jacr[:, self.qvel_index]
        osc.J_full[:, :] = np.vstack([osc.J_pos, osc.J_ori])
        osc.joint_pos = d.qpos[self.qpos_index]
        osc.joint_vel = d.qvel[self.qvel_index]
        mass_matrix = np.ndarray(shape=(self.nv, self.nv), dtype=np.float64, order="C")
        mujoco.mj_fullM(self.m, mass_matrix, d.qM)
        osc.mass_matrix = mass_matrix[self.qvel_index, :][:, self.qvel_index]
        # OperationalSpaceController.run_controller
        desired_world_pos = origin_pos + np.dot(origin_ori, osc.goal_pos)
        desired_world_ori = np.dot(origin_ori, osc.goal_ori)
        ori_error = orientation_error(desired_world_ori, osc.ref_ori_mat)
        position_error = desired_world_pos - osc.ref_pos
        _, _, base_pos_vel, base_ori_vel = self._jac_vel(self.center_id)
        vel_pos_error = -(osc.ref_pos_vel - base_pos_vel)
        desired_force = np.multiply(position_error, osc.kp[0:3]) + np.multiply(
            vel_pos_error, osc.kd[0:3])
        vel_ori_error = -(osc.ref_ori_vel - base_ori_vel)
        desired_torque = np.multiply(ori_error, osc.kp[3:6]) + np.multiply(
            vel_ori_error, osc.kd[3:6])
        lambda_full, lambda_pos, lambda_ori, nullspace_matrix = opspace_matrices(
            osc.mass_matrix, osc.J_full, osc.J_pos, osc.J_ori)
        if osc.uncoupling:
            decoupled_wrench = np.concatenate([np.dot(lambda_pos, desired_force),
                                               np.dot(lambda_ori, desired_torque)])
        else:
            decoupled_wrench = np.dot(lambda_full, np.concatenate([desired_force, desired_torque]))
        osc.torques = np.dot(osc.J_full.T, decoupled_wrench) + d.qfrc_bias[self.qvel_index]
        osc.torques += nullspace_torques(osc.mass_matrix, nullspace_matrix, osc.initial_joint,
                                         osc.joint_pos, osc.joint_vel)
        osc.new_update = True
        # FixedBaseRobot.control: each enabled part's action, clipped to its ctrlrange
        # SimpleGripController.run_controller: a function of its goal alone
        grip = self.grip
        grip.joint_pos = d.qpos[grip.qpos_index]
        grip.joint_vel = d.qvel[grip.qvel_index]
        grip.vels = self.grip_bias + self.grip_weight * np.array(grip.goal_qvel)
        # FixedBaseRobot.control: each enabled part's action, clipped to its ctrlrange
        for controller, idx, low, high in self.parts:
            applied = osc.torques if controller is osc else grip.vels
            d.ctrl[idx] = np.clip(applied, low, high)
