"""The drivers' arm controller: accepts, executes, replaces and e-stops joint trajectories.

Pure Python over ``joint_trajectory`` (the contract's trajectory semantics and rejection
classes), shared by both drivers like ros2_control's trajectory controller is shared by real
and mock hardware: sim_bridge_node feeds it commands and sim time and sends its setpoints to the
simulated joint servos; mock_driver_node feeds it wall time and takes its setpoints as the joint
state (kinematic, perfect tracking). Time is always the driver's.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from cell_core.description import CellDescription
from cell_core.joint_trajectory import (
    JointLimits,
    JointSpline,
    RejectionReason,
    TrajectoryRejected,
    stop_spline,
    validate_trajectory,
)
from cell_core.robot_model import joint_position_limits
from cell_core.trajectory_command import TrajectoryCommand


def joint_limits_for(cell: CellDescription) -> JointLimits:
    arm = cell.arm
    position_limits = np.array(joint_position_limits(arm))
    return JointLimits(
        joint_names=arm.joint_names,
        lower_rad=position_limits[:, 0],
        upper_rad=position_limits[:, 1],
        velocity_rad_s=np.array(arm.velocity_limits_rad_s),
        acceleration_rad_s2=np.array(arm.acceleration_limits_rad_s2),
    )


class ControllerState(enum.Enum):
    HOLDING = "holding"
    EXECUTING = "executing"
    STOPPING = "stopping"  # e-stop pressed, decelerating
    ESTOPPED = "estopped"  # e-stop pressed, at standstill


@dataclass(frozen=True)
class Rejection:
    time_s: float
    reason: RejectionReason
    detail: str


class ArmController:
    def __init__(self, limits: JointLimits, positions_rad: np.ndarray,
                 start_tolerance_rad: float = 0.01):
        self.limits = limits
        self.start_tolerance_rad = start_tolerance_rad
        self._hold_positions = np.array(positions_rad, dtype=float)
        self._active: JointSpline | None = None
        self._estop = False
        self.accepted_count = 0
        self.rejected_count = 0
        self.last_rejection: Rejection | None = None
        self.estop_pressed_time_s: float | None = None

    @property
    def estop_active(self) -> bool:
        return self._estop

    def state(self, now_s: float) -> ControllerState:
        running = self._active is not None and now_s < self._active.end_time_s
        if self._estop:
            return ControllerState.STOPPING if running else ControllerState.ESTOPPED
        return ControllerState.EXECUTING if running else ControllerState.HOLDING

    def setpoint(self, now_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Desired (positions, velocities) at ``now_s``."""
        if self._active is None:
            return self._hold_positions.copy(), np.zeros_like(self._hold_positions)
        positions, velocities = self._active.sample(now_s)
        if now_s >= self._active.end_time_s:
            self._hold_positions = self._active.final_positions
            self._active = None
            return self._hold_positions.copy(), np.zeros_like(positions)
        if now_s < self._active.start_time_s:  # stamped in the future: hold until it starts
            return self._hold_positions.copy(), np.zeros_like(positions)
        return positions, velocities

    def submit(self, command: TrajectoryCommand, measured_positions: np.ndarray,
               now_s: float) -> JointSpline:
        """Validate and start ``command``, replacing any running trajectory.

        Raises ``TrajectoryRejected``; a rejected command changes nothing.
        """
        try:
            if self._estop:
                raise TrajectoryRejected(RejectionReason.ESTOP_ACTIVE,
                                         "the e-stop is pressed; release it first")
            _, setpoint_velocities = self.setpoint(now_s)
            spline = validate_trajectory(command, self.limits, measured_positions,
                                         setpoint_velocities, now_s, self.start_tolerance_rad)
        except TrajectoryRejected as rejection:
            self.rejected_count += 1
            self.last_rejection = Rejection(now_s, rejection.reason, rejection.detail)
            raise
        self.accepted_count += 1
        self._hold_positions = spline.sample(spline.start_time_s)[0]
        self._active = spline
        return spline

    def set_estop(self, pressed: bool, now_s: float) -> None:
        """Pressed: controlled stop at the acceleration limits, replacing the running trajectory.
        Released: the arm holds where it stopped; the old trajectory is never resumed."""
        if pressed and not self._estop:
            self.estop_pressed_time_s = now_s
            positions, velocities = self.setpoint(now_s)
            self._active = stop_spline(positions, velocities, self.limits.acceleration_rad_s2,
                                       now_s)
            self._hold_positions = self._active.final_positions
        # On release the stop (if still decelerating) runs to its end; nothing else resumes.
        self._estop = pressed

    def hold_at(self, positions_rad: np.ndarray) -> None:
        """Drop any trajectory and hold ``positions_rad`` (scene reset)."""
        self._active = None
        self._hold_positions = np.array(positions_rad, dtype=float)


def controller_status(controller: ArmController, now_s: float) -> tuple[str, str, dict]:
    """The contract's ``<driver>: arm_controller`` diagnostic: (level, message, values).

    level is "ok", "warn" (e-stop) or "error" (a rejection in the last 2 s).
    """
    state = controller.state(now_s)
    rejection = controller.last_rejection
    level = "ok"
    if state in (ControllerState.STOPPING, ControllerState.ESTOPPED):
        level = "warn"
    if rejection is not None and now_s - rejection.time_s < 2.0:
        level = "error"
    message = f"rejected: {rejection.reason.value}" if level == "error" else state.value
    values = {
        "state": state.value,
        "accepted": controller.accepted_count,
        "rejected": controller.rejected_count,
        "last_rejection_reason": rejection.reason.value if rejection else "",
        "last_rejection_detail": rejection.detail if rejection else "",
        "last_rejection_time_s": f"{rejection.time_s:.3f}" if rejection else "",
        "estop_pressed_time_s": f"{controller.estop_pressed_time_s:.4f}"
        if controller.estop_pressed_time_s is not None else "",
    }
    return level, message, values
