"""The delay of the emulated vehicle's speed loop, which the rehearsal's lead_s predicts
(issue 12 deliverable 5, docs/vehicle_link.md "The membrane case").

The plant node realises a speed command through the robot file's first-order motor lag, so its
realised speed trails a slowly varying law by the lag + half the command interval (0.03 + 0.01 s
at 50 Hz): the 0.04 s of gr-demo's sim lead. The emulated vehicle runs the firmware's wheel PI
(its integral drives the measured, i.e. late, encoder speed onto the setpoint) on the same
motor: its real speed runs slightly *ahead* of the law. With the sim's 0.04 s lead the
rehearsal's speed was 0.05 s early; on a designed membrane (the slope does all the turning,
κ = k sin θ / v²) that circularised the orbit (e −30 %, precession −4.4 %).
"""
from gr_robot_control.core.vehicle_emulator import speed_loop_delay_s
import pytest


def test_plant_actuation_delay_is_motor_lag_plus_half_the_command_interval():
    assert speed_loop_delay_s(firmware=False, command_rate_hz=25.0,
                              duration_s=20.0) == pytest.approx(0.05, abs=1e-3)


def test_the_firmware_speed_loop_runs_ahead_of_the_motor_lag():
    d = speed_loop_delay_s(duration_s=20.0)
    assert -0.02 < d < 0.0, d
    # without the PI's feedback and integral (feed-forward only) the motor lag is back
    ff_only = speed_loop_delay_s(firmware_config={'control': {'kp': 0.0, 'ki': 0.0}},
                                 duration_s=20.0)
    assert ff_only == pytest.approx(0.04, abs=0.004), ff_only


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match='command_rate_hz'):
        speed_loop_delay_s(command_rate_hz=0.0)
