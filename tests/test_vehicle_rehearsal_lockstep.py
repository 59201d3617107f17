"""The lockstep vehicle rehearsal (`gr-demo --vehicle-link`, issue 12 deliverable 5) meets its
precision goal: precession within 3 % and radial period within 1 % of the prediction.

The whole hardware graph (natnet_bridge → state → controller → vehicle_link) runs in this
process on real DDS, the emulated vehicle (the firmware modules on the plant's physics) in its
own process over the real protocol on loopback UDP, both on the vehicle's virtual clock
(core/vehicle_lockstep.py), from a standing start. The run is compared with the offline
prediction from its own start, as summary.json reports it. Spacetime: the fast Schwarzschild
table of closed_loop_support (radial period ≈ 9.7 s), so that 3 radial periods fit a test;
the wall-time rehearsal of the same code misses the precession goal on this machine (its
stalls: docs/vehicle_link.md), the lockstep one cannot be moved by them.

Also the clock channel's own contract (bytes, never backwards, ACK after the clock is set).
"""
import json
import socket
import time

from closed_loop_support import write_spacetime
from gr_robot_control.core import vehicle_lockstep as ls
import pytest


def _rel(summary, key):
    m, p = summary['measured'][key], summary['predicted'][key]
    return (m - p) / p


def test_clock_packets_round_trip_and_reject_other_bytes():
    assert ls.parse_clock_packet(ls.clock_packet(123456789)) == (False, 123456789)
    assert ls.parse_clock_packet(ls.clock_packet(7, ack=True)) == (True, 7)
    assert ls.parse_clock_packet(b'GRCK' + b'\0' * 7) is None
    assert ls.parse_clock_packet(b'XXXX' + b'\0' * 8) is None
    with pytest.raises(ValueError, match='t_ns must be a u64, got -1'):
        ls.clock_packet(-1)


def test_the_host_clock_is_set_before_the_ack_and_never_goes_back():
    seen = []
    follower = ls.ClockFollower(seen.append).start()
    leader = ls.ClockLeader(follower.address)
    try:
        assert leader.advance(2_000_000_000, lambda: False)
        assert seen == [2_000_000_000]          # set before the ACK came back
        assert leader.advance(1_000_000_000, lambda: False)   # an old instant: ACKed only
        assert seen == [2_000_000_000]
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.sendto(b'not a clock', follower.address)
        s.close()
        t0 = time.monotonic()
        while follower.bad == 0 and time.monotonic() - t0 < 2.0:
            time.sleep(0.01)
        assert follower.bad == 1 and follower.t_ns == 2_000_000_000
        assert not leader.advance(3, lambda: True)   # stopped: returns at once
    finally:
        leader.close()
        follower.stop()


def test_lockstep_udp_rehearsal_meets_the_precision_goal(tmp_path, ros_domain_id):
    from gr_bringup.cli.vehicle_rehearsal import run_rehearsal
    st = write_spacetime(tmp_path / 'fast.yaml')
    out = tmp_path / 'run'
    s = run_rehearsal(out, 'udp', spacetime=str(st), r0_m=0.3, heading_deg=90.0, orbits=3,
                      domain_id=ros_domain_id, quiet=True, clock='lockstep',
                      real_time_factor=0.0)
    run = json.loads((out / 'run.json').read_text())
    assert run['vehicle_clock'] == 'lockstep' and run['orbits'] >= 3
    assert _rel(s, 'precession_rad_per_orbit') == pytest.approx(0.0, abs=0.03), s
    assert _rel(s, 'radial_period_s') == pytest.approx(0.0, abs=0.01), s
    # every step waited for its own command (none released by the timeout), over a clean link
    assert run['lockstep']['timeouts'] == 0, run['lockstep']
    assert run['lockstep']['steps'] > 40 * run['sim_time_s']
    assert run['link']['lost'] == 0 and run['link']['bad_frames'] == 0
    # the vehicle realised the commanded turn (the firmware PI and the motors in the loop)
    assert run['tracking']['omega_real_over_cmd'] == pytest.approx(1.0, abs=0.01)
    assert run['controller_mode_at_end'] == 'run'


def test_lockstep_rehearsal_on_a_designed_membrane_meets_the_goal(tmp_path, ros_domain_id):
    """The membrane case (docs/vehicle_link.md): on the designed membrane the slope does all
    the turning, so the path depends on the real speed against v(r); the lead is the vehicle's
    own speed-loop delay (the firmware PI: slightly negative, so 0), not the plant's 0.04 s,
    which made the speed early and circularised the orbit (precession −4.4 %, e −31 %)."""
    from gr_bringup.cli.vehicle_rehearsal import run_rehearsal
    st = write_spacetime(tmp_path / 'fast.yaml')
    out = tmp_path / 'run'
    s = run_rehearsal(out, 'udp', spacetime=str(st), r0_m=0.3, heading_deg=90.0, orbits=3,
                      domain_id=ros_domain_id, quiet=True, clock='lockstep', design=True,
                      real_time_factor=0.0)
    run = json.loads((out / 'run.json').read_text())
    assert s['membrane'] != 'flat_floor' and run['orbits'] >= 3
    assert -0.02 < run['speed_loop_delay_s'] < 0.0 and run['lead_s'] == 0.0, run
    assert _rel(s, 'precession_rad_per_orbit') == pytest.approx(0.0, abs=0.03), s
    assert _rel(s, 'radial_period_s') == pytest.approx(0.0, abs=0.01), s
    assert _rel(s, 'eccentricity') == pytest.approx(0.0, abs=0.1), s
    assert run['lockstep']['timeouts'] == 0, run['lockstep']
