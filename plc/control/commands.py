"""What a state asks of one motor: the motor-command helpers every controller uses."""

from __future__ import annotations

from plc.core.images import DriveMode, MotorCommand, MotorFeedback


def velocity(speed_rad_s: float) -> MotorCommand:
    return MotorCommand(DriveMode.VELOCITY, 0.0, speed_rad_s, True)


def current(current_A: float) -> MotorCommand:
    return MotorCommand(DriveMode.CURRENT, current_A, 0.0, True)


FREE = MotorCommand(DriveMode.DISABLED, 0.0, 0.0, True)  # drive off, brake released: cable runs free
HELD = MotorCommand(DriveMode.DISABLED, 0.0, 0.0, False)  # drive off, brake holds: no standstill power


def brake_then_off(fb: MotorFeedback, holding: MotorCommand) -> MotorCommand:
    """Engage the brake; keep `holding` until the brake reports engaged, then switch the drive off."""
    if fb.brake_engaged:
        return HELD
    return MotorCommand(holding.mode, holding.current_set_A, holding.speed_set_rad_s, False)


def release_then(fb: MotorFeedback, cmd: MotorCommand) -> MotorCommand:
    """Release the brake; hold still (velocity 0) until it reports released, then apply `cmd`."""
    if fb.brake_engaged:
        return MotorCommand(DriveMode.VELOCITY, 0.0, 0.0, True)
    return cmd
