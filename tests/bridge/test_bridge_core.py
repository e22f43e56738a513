"""The bridge's ROS-free core: frames, the safety layer, hold rules, PX4 fields, the emulator."""
import math

import numpy as np
import pytest

from feddpr_bridge import px4
from feddpr_bridge.bridge import BridgeCore
from feddpr_bridge.emulator import VehicleEmulator
from feddpr_bridge.frames import AreaFrame, enu_to_ned, ned_to_enu
from feddpr_bridge.safety import SafetyLimits
from feddpr_bridge.stacks import STACKS, rotate_by_quaternion, stack_profile

AREA_M, MARGIN_M, A_MAX = 300.0, 10.0, 5.0


def make_core(frame="enu", origin=(150.0, 150.0), no_fly=(), **kw):
    limits = SafetyLimits(area_size_m=AREA_M, braking_mps2=A_MAX, fence_margin_m=MARGIN_M,
                          no_fly=no_fly)
    core = BridgeCore(AreaFrame(frame, origin), limits, max_acceleration_mps2=A_MAX,
                      step_s=1.0, altitude_m=100.0, **kw)
    core.set_enabled(True)
    return core


def fly(core, vehicle, action, seconds, rate_hz=20.0, action_every_s=1.0):
    """Fly a closed loop: odometry into the core, its setpoints into the vehicle."""
    dt, t, next_action, track = 1.0 / rate_hz, 0.0, 0.0, []
    while t < seconds:
        m = vehicle.measure()
        if m is not None:
            state = core.on_state(t, m.position, m.velocity)
            track.append((state.x_m, state.y_m))
        if t >= next_action:
            core.on_action(t, action)
            next_action += action_every_s
        setpoint = core.tick(t)
        if setpoint is not None:
            vehicle.command(t, setpoint.velocity_local)
        vehicle.advance(t, dt)
        t += dt
    return np.array(track)


@pytest.mark.parametrize("frame", ["enu", "ned"])
def test_conversions_round_trip(frame):
    area = AreaFrame(frame, (120.0, 80.0))
    local = (3.0, -4.0, 7.0) if frame == "enu" else enu_to_ned(3.0, -4.0, 7.0)
    state = area.to_area(local, local)
    assert (state.x_m, state.y_m, state.altitude_m) == pytest.approx((123.0, 76.0, 7.0))
    assert (state.vx_mps, state.vy_mps, state.vz_mps) == pytest.approx((3.0, -4.0, 7.0))
    assert area.to_local_position(state.x_m, state.y_m, state.altitude_m) == pytest.approx(local)
    assert area.to_local_velocity(3.0, -4.0, 7.0) == pytest.approx(local)
    assert ned_to_enu(*enu_to_ned(1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)
    assert enu_to_ned(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)


def test_nothing_is_sent_until_enabled_explicitly():
    core = make_core()
    core.set_enabled(False)
    core.on_state(0.0, (0, 0, 100), (0, 0, 0))
    core.on_action(0.0, (1.0, 0.0))
    assert core.tick(0.1) is None
    core.set_enabled(True)
    assert core.tick(0.1).reasons == ("no_action",)   # a re-enable waits for a fresh action


def test_action_sets_the_velocity_target_of_eq_4():
    core = make_core()
    core.on_state(0.0, (0, 0, 100), (2.0, -1.0, 0))
    assert core.on_action(0.0, (0.5, 3.0)) is None            # clipped to [-1, 1]
    setpoint = core.tick(0.05)
    assert setpoint.mode == "policy" and setpoint.reasons == ()
    assert setpoint.velocity_area[:2] == pytest.approx((2.0 + 0.5 * A_MAX, -1.0 + A_MAX))


def test_policy_driven_into_the_geofence_is_stopped():
    core = make_core()
    vehicle = VehicleEmulator(start_enu=(0.0, 0.0, 100.0), max_acceleration_mps2=A_MAX,
                              seed=1)
    track = fly(core, vehicle, (1.0, 0.0), seconds=60.0)
    fence = AREA_M - MARGIN_M
    assert track[:, 0].max() <= fence + 1.0          # lag and noise stay within a metre
    assert track[-1, 0] > fence - 3.0                # it got there, at full policy speed
    assert core.counts["geofence"] > 0


def test_policy_driven_into_a_no_fly_disc_is_stopped():
    zone = (220.0, 150.0, 15.0)
    core = make_core(no_fly=(zone,))
    vehicle = VehicleEmulator(start_enu=(0.0, 0.0, 100.0), max_acceleration_mps2=A_MAX,
                              seed=2)
    track = fly(core, vehicle, (1.0, 0.0), seconds=40.0)
    distance = np.hypot(track[:, 0] - zone[0], track[:, 1] - zone[1])
    assert distance.min() >= zone[2]                  # never inside the disc
    assert distance.min() < zone[2] + 2.0 + 2.0       # but up to its margin
    assert core.counts["no_fly"] > 0


def test_without_the_safety_layer_the_same_flight_leaves_the_area():
    # the control experiment: the fence, not the emulator, stopped the flight above
    core = make_core()
    core.limits = SafetyLimits(area_size_m=1e6, braking_mps2=A_MAX, fence_margin_m=0.0)
    vehicle = VehicleEmulator(start_enu=(0.0, 0.0, 100.0), max_acceleration_mps2=A_MAX)
    track = fly(core, vehicle, (1.0, 0.0), seconds=60.0)
    assert track[:, 0].max() > AREA_M


def test_stale_state_brings_a_hold_within_the_deadline():
    core = make_core(deadline_s=0.5)
    core.on_state(0.0, (0, 0, 100), (5.0, 0, 0))
    core.on_action(0.0, (1.0, 0.0))
    assert core.tick(0.5).mode == "policy"
    held = core.tick(0.55)
    assert held.mode == "hold" and held.reasons == ("stale_state",)
    assert held.velocity_local == (0.0, 0.0, 0.0)


def test_stale_action_holds_after_its_step_and_the_deadline():
    core = make_core(deadline_s=0.5)
    core.on_state(0.0, (0, 0, 100), (0, 0, 0))
    core.on_action(0.0, (1.0, 0.0))
    for t in np.arange(0.05, 1.55, 0.05):
        core.on_state(t, (0, 0, 100), (0, 0, 0))
    assert core.tick(1.5).mode == "policy"
    assert core.tick(1.55).reasons[0] == "stale_action"


@pytest.mark.parametrize("bad", [(math.nan, 0.0), (0.0, math.inf), (1.0,), (1.0, 2.0, 3.0)])
def test_non_finite_or_malformed_actions_are_refused(bad):
    core = make_core()
    core.on_state(0.0, (0, 0, 100), (0, 0, 0))
    core.on_action(0.0, (0.2, 0.0))
    before = core.tick(0.1).velocity_area
    assert core.on_action(0.1, bad) is not None
    assert core.tick(0.2).velocity_area == before
    assert sum(core.counts.values()) >= 1


def test_non_finite_state_is_refused_and_ages_into_a_hold():
    core = make_core()
    core.on_state(0.0, (0, 0, 100), (0, 0, 0))
    core.on_action(0.0, (1.0, 0.0))
    assert core.on_state(0.3, (math.nan, 0, 100), (0, 0, 0)) is None
    assert core.counts["non_finite_state"] == 1
    assert core.tick(0.6).reasons == ("stale_state",)


def test_speed_is_capped():
    limits = SafetyLimits(area_size_m=AREA_M, braking_mps2=A_MAX, max_speed_mps=8.0)
    filtered = limits.filter(150.0, 150.0, 30.0, 40.0)
    assert math.hypot(filtered.vx_mps, filtered.vy_mps) == pytest.approx(8.0)
    assert filtered.reasons == ("speed_cap",)


def test_stopping_speed_stops_within_the_distance():
    limits = SafetyLimits(area_size_m=AREA_M, braking_mps2=4.0, reaction_s=0.5)
    for d in (0.5, 5.0, 50.0):
        v = limits.stopping_speed(d)
        assert v * 0.5 + v * v / (2 * 4.0) == pytest.approx(d)
    assert limits.stopping_speed(-1.0) == 0.0


@pytest.mark.parametrize("kwargs", [dict(area_size_m=0.0), dict(braking_mps2=-1.0),
                                    dict(fence_margin_m=200.0),
                                    dict(no_fly=((1.0, 2.0, -3.0),)),
                                    dict(max_speed_mps=math.nan)])
def test_invalid_limits_fail_fast(kwargs):
    values = dict(area_size_m=AREA_M, braking_mps2=A_MAX) | kwargs
    with pytest.raises(ValueError):
        SafetyLimits(**values)


def test_stack_profiles():
    assert set(STACKS) == {"mavros", "ardupilot", "as2", "px4"}
    assert stack_profile("px4").frame == "ned"
    assert all(stack_profile(s).frame == "enu" for s in ("mavros", "ardupilot", "as2"))
    with pytest.raises(ValueError, match="one of"):
        stack_profile("dji")


def test_quaternion_rotation():
    yaw90 = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    assert rotate_by_quaternion((1.0, 0.0, 0.0), yaw90) == pytest.approx((0.0, 1.0, 0.0))
    assert rotate_by_quaternion((1.0, 2.0, 3.0), (0, 0, 0, 1)) == pytest.approx((1, 2, 3))


def test_px4_names_fields_and_heartbeat():
    assert px4.topic(0, "fmu/in/trajectory_setpoint") == "/fmu/in/trajectory_setpoint"
    assert px4.topic(2, "fmu/out/vehicle_odometry", "_v1") == "/px4_2/fmu/out/vehicle_odometry_v1"
    sp = px4.trajectory_setpoint((1.0, 2.0, -0.5), now_ns=1_234_567_890)
    assert sp["timestamp"] == 1_234_567
    assert sp["velocity"] == [1.0, 2.0, -0.5]
    assert all(math.isnan(v) for v in sp["position"] + sp["acceleration"])
    with pytest.raises(ValueError):
        px4.trajectory_setpoint((math.nan, 0.0, 0.0), 0)
    mode = px4.offboard_control_mode(0)
    assert mode["velocity"] and not mode["position"]
    beat = px4.Heartbeat(rate_hz=10.0)
    sent = [t for t in np.arange(0.0, 2.0, 0.01) if beat.due(float(t), enabled=True)]
    assert 19 <= len(sent) <= 21                            # 10 Hz, well above PX4's 2 Hz
    assert not beat.due(3.0, enabled=False)
    with pytest.raises(ValueError):
        px4.Heartbeat(rate_hz=1.0)
    # a body-frame velocity, yawed 90 degrees (nose east in NED), comes out pointing east
    q_wxyz = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))
    _, v = px4.odometry_to_ned((0, 0, 0), (1.0, 0.0, 0.0), px4.VELOCITY_FRAME_BODY_FRD, q_wxyz)
    assert v == pytest.approx((0.0, 1.0, 0.0))


def test_emulator_tracks_with_lag_and_brakes_when_setpoints_stop():
    vehicle = VehicleEmulator(lag_s=0.5, max_acceleration_mps2=100.0, position_noise_m=0.0,
                              velocity_noise_mps=0.0)
    vehicle.command(0.0, (4.0, 0.0, 0.0))
    for k in range(10):                                  # 0.5 s: one time constant
        vehicle.advance(k * 0.05, 0.05)
    assert vehicle.velocity[0] == pytest.approx(4.0 * (1 - math.exp(-1)), rel=0.05)
    for k in range(10, 200):                             # setpoints stopped at t = 0
        vehicle.advance(k * 0.05, 0.05)
    assert abs(vehicle.velocity[0]) < 0.05


def test_emulator_drops_measurements_at_its_rate_and_reports_its_frame():
    vehicle = VehicleEmulator(frame="ned", start_enu=(1.0, 2.0, 100.0), dropout=0.2, seed=3,
                              position_noise_m=0.0)
    samples = [vehicle.measure() for _ in range(2000)]
    dropped = sum(s is None for s in samples) / len(samples)
    assert 0.17 < dropped < 0.23
    assert next(s for s in samples if s).position == pytest.approx((2.0, 1.0, -100.0))
