"""How ArduSub turns MANUAL_CONTROL into thrust, for the stub (pure functions).

ArduSub (joystick.cpp, transform_manual_control_to_rc_override) maps the axes to RC-override
PWM with the pilot gain g (JS_GAIN, 0.1..1) and the throttle gain (JS_THR_GAIN):

    forward, lateral, yaw:  pwm = trunc(1500 + 0.4 * g * axis),            axis in -1000..1000
    throttle:               pwm = trunc((1500 - 500 * k) + k * z),  k = 0.8 * g * thr_gain
    each constrained to 1100..1900

and the motors read each channel normalised, n = (pwm - 1500) / 400 in [-1, 1] (throttle
positive = up). The driver's mapping (drivers/manual_control.py) is x = 1000 * surge,
z = 500 - 500 * heave, so with g = 1 and thr_gain = 1 the command comes back to within the
PWM quantisation of 1/400:

    surge = n_forward,  sway = n_lateral,  yaw = n_yaw,  heave (+down) = -n_throttle

With ArduSub's default g = 0.5 every component is halved: set JS_GAIN to 1 (100 %) on the
vehicle, as configs/sim.toml does for the stub.

Thrusters: BlueROV2 "vectored" frame (AP_Motors6DOF, SUB_FRAME_VECTORED): factors per motor
over (roll, pitch, yaw, throttle, forward, lateral); output pwm = 1500 + 400 * clamp(mix).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "VECTORED_FRAME_FACTORS",
    "RcChannels",
    "manual_control_to_rc",
    "rc_to_command",
    "thruster_pwm",
]

# (roll, pitch, yaw, throttle, forward, lateral) per motor, AP_Motors6DOF SUB_FRAME_VECTORED.
VECTORED_FRAME_FACTORS: tuple[tuple[float, float, float, float, float, float], ...] = (
    (0.0, 0.0, 1.0, 0.0, -1.0, 1.0),
    (0.0, 0.0, -1.0, 0.0, -1.0, -1.0),
    (0.0, 0.0, -1.0, 0.0, 1.0, 1.0),
    (0.0, 0.0, 1.0, 0.0, 1.0, -1.0),
    (1.0, 0.0, 0.0, -1.0, 0.0, 0.0),
    (-1.0, 0.0, 0.0, -1.0, 0.0, 0.0),
)


@dataclass(frozen=True)
class RcChannels:
    """The RC-override PWM [us] that ArduSub derives from MANUAL_CONTROL."""

    throttle: int
    yaw: int
    forward: int
    lateral: int


def _constrain_pwm(value: float) -> int:
    # constrain_int16(float, 1100, 1900): C++ converts the float to int16 by truncation.
    return max(1100, min(1900, int(value)))


def manual_control_to_rc(
    x: int, y: int, z: int, r: int, gain: float = 1.0, throttle_gain: float = 1.0
) -> RcChannels:
    """ArduSub's transform_manual_control_to_rc_override for the axes we use."""
    rpy_scale = 0.4 * gain
    throttle_scale = 0.8 * gain * throttle_gain
    throttle_base = int(1500 - 500 * throttle_scale)  # int16_t in ArduSub
    return RcChannels(
        throttle=_constrain_pwm(z * throttle_scale + throttle_base),
        yaw=_constrain_pwm(r * rpy_scale + 1500),
        forward=_constrain_pwm(x * rpy_scale + 1500),
        lateral=_constrain_pwm(y * rpy_scale + 1500),
    )


def rc_to_command(rc: RcChannels) -> tuple[float, float, float, float]:
    """Normalised (surge, sway, heave +down, yaw) from the RC channels: n = (pwm - 1500) / 400."""

    def norm(pwm: int) -> float:
        return (pwm - 1500) / 400.0

    return (norm(rc.forward), norm(rc.lateral), -norm(rc.throttle), norm(rc.yaw))


def thruster_pwm(command: tuple[float, float, float, float], armed: bool) -> tuple[int, ...]:
    """Per-thruster PWM [us] (6 motors, then 2 unused outputs at 0) for SERVO_OUTPUT_RAW.

    Disarmed ArduSub holds every thruster at its trim, 1500 us.
    """
    surge, sway, heave, yaw = command
    if not armed:
        return (1500,) * 6 + (0, 0)
    inputs = (0.0, 0.0, yaw, -heave, surge, sway)  # throttle + is up
    pwm = []
    for factors in VECTORED_FRAME_FACTORS:
        mix = sum(f * v for f, v in zip(factors, inputs, strict=True))
        pwm.append(int(round(1500 + 400 * max(-1.0, min(1.0, mix)))))
    return tuple(pwm) + (0, 0)
