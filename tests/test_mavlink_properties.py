"""The MAVLink adapter's receive path, driven directly with pymavlink message objects
(no link, no thread: ``MavlinkAutopilot._detached`` with a clock the test owns).

Each defect users reported has a test here; the hypothesis tests then throw arbitrary
message sequences at it (any field NaN, inf or huge, any sender, any order, time
jumps) and check what must always hold: the attitude history's times and values stay
aligned and increasing, the status is finite or marked missing, nothing escapes.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perch.autopilot.mavlink import (
    COUNTERS,
    ClockVerdict,
    MavlinkAutopilot,
    MavlinkConfig,
    _ClockSync,
    mavutil,
)
from perch.messages import STATUS_FIELDS
from perch.sim.autopilot import SimAutopilot

mavlink: Any = mavutil.mavlink
AP_SYS, AP_COMP = 1, 1
GIMBAL = 154


class Clock:
    """The adapter's local monotonic clock, moved by the test."""

    def __init__(self, t_s: float = 100.0) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


def sent(msg: Any, system: int = AP_SYS, component: int = AP_COMP) -> Any:
    """``msg`` as if received from ``system``/``component``."""
    msg._header = mavlink.MAVLink_header(msg.id, srcSystem=system, srcComponent=component)
    return msg


def heartbeat(armed: bool = True, custom_mode: int = 4) -> Any:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
        mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, custom_mode,
        mavlink.MAV_STATE_ACTIVE, 3)


def attitude(boot_ms: int, roll: float = 0.1, pitch: float = -0.05, yaw: float = 0.3,
             yawspeed: float = 0.2) -> Any:
    return mavlink.MAVLink_attitude_message(boot_ms, roll, pitch, yaw, 0.0, 0.0, yawspeed)


def local_position(boot_ms: int, z: float = -2.0, vn: float = 1.0, ve: float = 0.0,
                   vd: float = 0.0) -> Any:
    return mavlink.MAVLink_local_position_ned_message(boot_ms, 0.0, 0.0, z, vn, ve, vd)


def landed_state(state: int) -> Any:
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, state)


def adapter(clock: Clock | None = None, **config: Any) -> tuple[MavlinkAutopilot, Clock]:
    clock = clock if clock is not None else Clock()
    ap = MavlinkAutopilot._detached(MavlinkConfig(**config), monotonic=clock)
    ap._handle(sent(heartbeat()))
    return ap, clock


def flying(ap: MavlinkAutopilot, clock: Clock, boot_ms: int = 10_000, n: int = 10,
           period_ms: int = 20) -> int:
    """``n`` ATTITUDE, LOCAL_POSITION_NED and EXTENDED_SYS_STATE samples, one per
    ``period_ms``, the clock moving with them; returns the next boot_ms."""
    for _ in range(n):
        ap._handle(sent(attitude(boot_ms)))
        ap._handle(sent(local_position(boot_ms)))
        ap._handle(sent(landed_state(mavlink.MAV_LANDED_STATE_IN_AIR)))
        boot_ms += period_ms
        clock.t_s += period_ms * 1e-3
    return boot_ms


def history_consistent(ap: MavlinkAutopilot) -> None:
    times = ap._attitudes.times_s
    assert len(times) == len(ap._attitudes.samples)
    assert all(a.t_s == t for a, t in zip(ap._attitudes.samples, times, strict=True))
    assert all(b > a for a, b in itertools.pairwise(times))


# ---------------------------------------------------------------- 1: non-finite fields


@pytest.mark.parametrize("field", ["roll", "pitch", "yaw", "yawspeed"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_one_non_finite_attitude_is_dropped_alone(field: str, bad: float) -> None:
    ap, clock = adapter()
    boot = flying(ap, clock, n=5)
    ap._handle(sent(attitude(boot, **{field: bad})))
    assert ap.counters()["dropped_nonfinite"] == 1
    history_consistent(ap)
    boot = flying(ap, clock, boot_ms=boot + 20, n=5)
    history_consistent(ap)
    assert len(ap._attitudes.times_s) == 10
    # The history still interpolates everywhere inside it (the old code raised or gave None).
    t_mid = ap._local_from_boot(ap._attitudes.times_s[4] + 0.01)
    att = ap.attitude_at(t_mid)
    assert att is not None and att.roll_rad == pytest.approx(0.1)
    status = ap.status()
    assert status.velocity_s is not None and all(math.isfinite(v) for v in status.velocity_s)


def test_non_finite_local_position_is_dropped_and_the_last_good_one_kept() -> None:
    ap, clock = adapter()
    boot = flying(ap, clock, n=3)
    ap._handle(sent(local_position(boot, z=math.nan)))
    ap._handle(sent(local_position(boot + 1, vn=1e9)))  # finite, impossible
    counters = ap.counters()
    assert counters["dropped_nonfinite"] == 1 and counters["dropped_out_of_range"] == 1
    assert ap.status().altitude_m == pytest.approx(2.0)


def test_counters_have_every_key_and_the_simulated_autopilot_has_the_method() -> None:
    ap, _ = adapter()
    assert set(ap.counters()) == set(COUNTERS)
    assert all(v == 0 for v in ap.counters().values())
    assert SimAutopilot.counters(object.__new__(SimAutopilot)) == {}  # type: ignore[arg-type]


# ---------------------------------------------------------------- 2: other components


def test_attitude_from_a_gimbal_of_the_same_system_is_ignored() -> None:
    ap, clock = adapter()
    boot = flying(ap, clock, n=5)
    ap._handle(sent(attitude(boot, roll=1.2), component=GIMBAL))
    ap._handle(sent(local_position(boot, z=-50.0), component=GIMBAL))
    ap._handle(sent(attitude(boot + 20, roll=1.2), system=7, component=AP_COMP))
    counters = ap.counters()
    assert counters["dropped_foreign_component"] == 2
    assert counters["dropped_foreign_system"] == 1
    assert all(a.roll_rad == pytest.approx(0.1) for a in ap._attitudes.samples)
    assert ap.status().altitude_m == pytest.approx(2.0)


def ack_waiter(ap: MavlinkAutopilot, command: int) -> Any:
    import queue
    waiter: queue.Queue[int] = queue.Queue()
    ap._ack_waiters[command] = waiter
    return waiter


def test_command_ack_counts_only_from_the_autopilot_and_addressed_to_perch() -> None:
    ap, _ = adapter()
    cmd = mavlink.MAV_CMD_DO_SET_MODE
    waiter = ack_waiter(ap, cmd)
    accepted = mavlink.MAV_RESULT_ACCEPTED
    ap._handle(sent(mavlink.MAVLink_command_ack_message(cmd, accepted), component=GIMBAL))
    ap._handle(sent(mavlink.MAVLink_command_ack_message(
        cmd, accepted, target_system=254, target_component=190)))  # for a ground station
    ap._handle(sent(mavlink.MAVLink_command_ack_message(
        cmd, accepted, target_system=255, target_component=190)))  # perch's system, not it
    assert waiter.empty()
    counters = ap.counters()
    assert counters["dropped_foreign_component"] == 1 and counters["dropped_not_for_us"] == 2
    ap._handle(sent(mavlink.MAVLink_command_ack_message(
        cmd, accepted, target_system=255, target_component=191)))
    ap._handle(sent(mavlink.MAVLink_command_ack_message(cmd, accepted)))  # 0 = broadcast
    assert waiter.qsize() == 2


def test_heartbeat_of_another_component_does_not_feed_the_link() -> None:
    ap, clock = adapter()
    clock.t_s += 10.0
    ap._handle(sent(heartbeat(), component=GIMBAL))
    assert ap._last_hb_local == pytest.approx(100.0)  # still the autopilot's
    assert ap.counters()["dropped_foreign_component"] == 1


# ---------------------------------------------------------------- 3: stale data


def test_fields_go_missing_when_their_streams_stop_while_heartbeats_continue() -> None:
    ap, clock = adapter(stale_after_s=1.5)
    flying(ap, clock, n=10)
    st = ap.status()
    assert st.velocity_s is not None and st.altitude_m is not None and st.attitude is not None
    assert st.ages_s["velocity_s"] < 0.1 and set(st.ages_s) == set(STATUS_FIELDS)
    for _ in range(5):  # 5 s of heartbeats only
        clock.t_s += 1.0
        ap._handle(sent(heartbeat()))
    st = ap.status()
    assert st.velocity_s is None and st.altitude_m is None and st.attitude is None
    assert st.yaw_rate_rad_s is None
    assert st.ages_s["velocity_s"] == pytest.approx(5.0, abs=0.05)
    assert st.ages_s["armed"] == pytest.approx(0.0)
    # in_air falls back to the (fresh) HEARTBEAT's armed flag, and says so by its age.
    assert st.in_air and not st.landed and st.ages_s["in_air"] == pytest.approx(0.0)


def test_velocity_with_a_stale_heading_is_missing() -> None:
    ap, clock = adapter()
    boot = flying(ap, clock, n=3)
    for _ in range(10):  # positions keep coming, attitudes stopped
        clock.t_s += 0.2
        boot += 200
        ap._handle(sent(local_position(boot)))
    st = ap.status()
    assert st.velocity_s is None and st.altitude_m is not None


def test_one_old_attitude_does_not_clear_the_history() -> None:
    ap, clock = adapter()
    boot = flying(ap, clock, boot_ms=10_000, n=20)
    before = ap._attitudes.times_s
    ap._handle(sent(attitude(7_000)))  # 3 s in the past: a replay, not a reboot
    assert ap._attitudes.times_s == before and ap.counters()["dropped_stale"] == 1
    assert ap.counters()["reboots"] == 0
    flying(ap, clock, boot_ms=boot, n=2)
    assert len(ap._attitudes.times_s) == len(before) + 2


def test_a_reboot_is_confirmed_by_a_new_running_clock() -> None:
    ap, clock = adapter()
    flying(ap, clock, boot_ms=60_000, n=20)
    for k in range(3):
        ap._handle(sent(attitude(100 + 20 * k)))
        clock.t_s += 0.02
    assert ap.counters()["reboots"] == 1
    assert ap._attitudes.times_s == (0.14,)
    history_consistent(ap)


def test_status_without_any_data_marks_everything_missing() -> None:
    ap = MavlinkAutopilot._detached(MavlinkConfig(), monotonic=Clock())
    st = ap.status()
    assert st.velocity_s is None and st.altitude_m is None and st.attitude is None
    assert all(math.isinf(st.ages_s[f]) for f in STATUS_FIELDS)
    assert st.age_s("armed") == math.inf
    with pytest.raises(ValueError, match="speed"):
        st.age_s("speed")


def test_stale_after_s_is_checked() -> None:
    with pytest.raises(ValueError, match="stale_after_s"):
        MavlinkConfig(stale_after_s=0.0)


# ---------------------------------------------------------------- 4: clock-sync minimum filter


def test_clock_sync_keeps_the_least_delayed_sample() -> None:
    sync = _ClockSync()
    # True offset 50 s; transport delays 30, 2, 40, 25 ms: the 2 ms sample wins, and
    # later, more delayed samples do not pull the offset up (beyond the drift allowance).
    for boot, delay in ((1.00, 0.030), (1.02, 0.002), (1.04, 0.040), (1.06, 0.025)):
        assert sync.update(boot, boot + 50.0 + delay) is ClockVerdict.NEW
    assert sync.offset_s == pytest.approx(50.002, abs=1e-5)
    # A sample with less delay than any before lowers it at once.
    sync.update(1.08, 1.08 + 50.0005)
    assert sync.offset_s == pytest.approx(50.0005, abs=1e-9)


def test_clock_sync_offset_drifts_up_slowly_when_delays_grow() -> None:
    sync = _ClockSync()
    sync.update(0.0, 10.0)  # offset 10.0
    sync.update(100.0, 110.5)  # 0.5 s more delay, 100 s later: rises by 100 ppm only
    assert sync.offset_s == pytest.approx(10.0 + 1e-4 * 100.5, abs=1e-9)


# ---------------------------------------------------------------- properties

_FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                    st.sampled_from([0.0, 0.5, -0.5, 3.0, 7.0, 1e30, math.nan, math.inf]))
_SENDERS = st.sampled_from([(AP_SYS, AP_COMP), (AP_SYS, AP_COMP), (AP_SYS, AP_COMP),
                            (AP_SYS, GIMBAL), (2, AP_COMP), (255, 190)])


@st.composite
def messages(draw: st.DrawFn) -> tuple[str, Any, tuple[int, int], float]:
    """(kind, message, sender, seconds the local clock moves before it)."""
    kind = draw(st.sampled_from(["ATTITUDE", "ATTITUDE", "ATTITUDE", "LOCAL_POSITION_NED",
                                 "EXTENDED_SYS_STATE", "HEARTBEAT", "COMMAND_ACK",
                                 "SYS_STATUS"]))
    boot_ms = draw(st.one_of(st.integers(0, 2**32 - 1), st.integers(0, 20_000)))
    if kind == "ATTITUDE":
        msg = attitude(boot_ms, *(draw(_FLOATS) for _ in range(4)))
        msg.rollspeed = draw(_FLOATS)
    elif kind == "LOCAL_POSITION_NED":
        msg = mavlink.MAVLink_local_position_ned_message(boot_ms,
                                                         *(draw(_FLOATS) for _ in range(6)))
    elif kind == "EXTENDED_SYS_STATE":
        msg = landed_state(draw(st.integers(0, 255)))
    elif kind == "HEARTBEAT":
        msg = heartbeat(armed=draw(st.booleans()), custom_mode=draw(st.sampled_from([4, 5, 9])))
    elif kind == "COMMAND_ACK":
        msg = mavlink.MAVLink_command_ack_message(
            mavlink.MAV_CMD_DO_SET_MODE, draw(st.integers(0, 9)),
            target_system=draw(st.sampled_from([0, 255, 254])),
            target_component=draw(st.sampled_from([0, 191, 190])))
    else:
        msg = mavlink.MAVLink_sys_status_message(*(draw(st.integers(0, 2**31)) for _ in range(3)),
                                                 0, 0, -1, -1, 0, 0, 0, 0, 0, 0)
    dt = draw(st.one_of(st.just(0.02), st.floats(0.0, 10.0), st.just(0.0)))
    return kind, msg, draw(_SENDERS), dt


@settings(derandomize=True, deadline=None, max_examples=150)
@given(st.lists(messages(), max_size=60))
def test_any_message_sequence_keeps_every_invariant(
        sequence: list[tuple[str, Any, tuple[int, int], float]]) -> None:
    clock = Clock()
    ap = MavlinkAutopilot._detached(MavlinkConfig(), monotonic=clock)
    ap._handle(sent(heartbeat()))
    for _, msg, (system, component), dt in sequence:
        clock.t_s += dt
        ap._handle(sent(msg, system, component))  # never raises
        history_consistent(ap)
        status = ap.status()
        if status.velocity_s is not None:
            assert all(math.isfinite(v) for v in status.velocity_s)
            assert status.ages_s["velocity_s"] <= ap.config.stale_limit_s
        for name in ("altitude_m", "yaw_rate_rad_s"):
            value = getattr(status, name)
            assert value is None or math.isfinite(value)
        if status.attitude is not None:
            assert math.isfinite(status.attitude.roll_rad)
        assert set(status.ages_s) == set(STATUS_FIELDS)
        assert all(age >= 0 for age in status.ages_s.values())
        t = ap.time_s() - 0.01
        att = ap.attitude_at(t)
        assert att is None or math.isfinite(att.roll_rad + att.pitch_rad)
    # Well-formed pymavlink messages are never "malformed": a bug would show here.
    assert ap.counters()["malformed"] == 0


@settings(derandomize=True, deadline=None, max_examples=100)
@given(st.lists(st.tuples(st.integers(0, 120_000), st.floats(0.0, 0.5)), max_size=80))
def test_any_boot_time_sequence_keeps_the_history_aligned(
        samples: list[tuple[int, float]]) -> None:
    clock = Clock()
    ap = MavlinkAutopilot._detached(MavlinkConfig(), monotonic=clock)
    ap._handle(sent(heartbeat()))
    for boot_ms, dt in samples:
        clock.t_s += dt
        ap._handle(sent(attitude(boot_ms)))
        history_consistent(ap)
    c = ap.counters()
    dropped = c["dropped_out_of_order"] + c["dropped_stale"]
    assert dropped + len(ap._attitudes.times_s) <= len(samples)  # each sample taken or dropped once
    assert c["malformed"] == 0


def test_the_staleness_limit_defaults_by_clock() -> None:
    assert MavlinkConfig().stale_limit_s == 1.5
    assert MavlinkConfig(clock="vehicle").stale_limit_s == 5.0
    assert MavlinkConfig(clock="vehicle", link_timeout_s=8.0).stale_limit_s == 8.0
    assert MavlinkConfig(clock="vehicle", stale_after_s=0.7).stale_limit_s == 0.7


# ---------------------------------------------------------------- 5: TIMESYNC round trips


def timesync(tc1_ns: int, ts1_ns: int) -> Any:
    return mavlink.MAVLink_timesync_message(tc1_ns, ts1_ns)


def round_trip(ap: MavlinkAutopilot, clock: Clock, offset_s: float, out_s: float,
               back_s: float) -> None:
    """One TIMESYNC request at ``clock`` and its reply as ArduPilot's handle_timesync
    gives it (tc1 = boot ns at arrival, ts1 echoed), ``out_s``/``back_s`` on each leg."""
    ts1 = ap._timesync.request(clock.t_s)
    boot_at_vehicle = clock.t_s + out_s - offset_s
    clock.t_s += out_s + back_s
    ap._handle(sent(timesync(round(boot_at_vehicle * 1e9), ts1)))


def test_timesync_takes_the_smallest_round_trip_and_beats_the_filter() -> None:
    ap, clock = adapter()
    true_offset = 100.0 - 5.0  # local = boot + 95 s
    # ATTITUDE stamped 30 ms before it arrives (sensing, queueing): the filter's offset
    # carries those 30 ms; it is all that is known before a TIMESYNC reply.
    for _ in range(5):
        ap._handle(sent(attitude(round((clock.t_s - true_offset - 0.030) * 1000))))
        clock.t_s += 0.02
    assert ap.clock_sync().source == "timestamps"
    assert ap.clock_sync().offset_s == pytest.approx(true_offset + 0.030, abs=1e-3)
    # Round trips with asymmetric legs; the 2 ms one bounds the error by 1 ms.
    for out_s, back_s in ((0.040, 0.010), (0.001, 0.001), (0.030, 0.002), (0.0, 0.2)):
        round_trip(ap, clock, true_offset, out_s, back_s)
        clock.t_s += 1.0
    sync = ap.clock_sync()
    assert sync.source == "timesync" and sync.rtt_s == pytest.approx(0.002, abs=1e-9)
    assert sync.offset_s == pytest.approx(true_offset, abs=1e-6)
    # attitude_at maps an image's time with it: the sample stamped at boot b is at b + 95.
    boot = ap._attitudes.times_s[-1]
    assert ap.attitude_at(boot + true_offset) is not None
    assert ap._boot_from_local(boot + true_offset) == pytest.approx(boot, abs=1e-6)


def test_timesync_replies_not_ours_or_impossible_are_dropped_and_counted() -> None:
    ap, clock = adapter()
    ap._handle(sent(timesync(5_000_000_000, 123)))  # a reply to another's request
    assert ap.counters()["dropped_not_for_us"] == 1
    ts1 = ap._timesync.request(clock.t_s)
    clock.t_s += 2.0  # a 2 s round trip: a reply out of a queue, refused
    ap._handle(sent(timesync(5_000_000_000, ts1)))
    assert ap.counters()["dropped_out_of_range"] == 1
    ap._handle(sent(timesync(0, 77)))  # the autopilot's own request: not a reply
    ap._handle(sent(timesync(5_000_000_000, ts1 + 1), component=GIMBAL))  # not the autopilot
    assert ap.counters()["dropped_foreign_component"] == 1
    assert ap.clock_sync().source == "none"  # no attitude either: nothing to relate


def test_without_replies_for_a_while_the_filter_takes_over_again() -> None:
    ap, clock = adapter()
    round_trip(ap, clock, 95.0, 0.001, 0.001)
    ap._handle(sent(attitude(round((clock.t_s - 95.0 - 0.010) * 1000))))
    assert ap.clock_sync().source == "timesync"
    clock.t_s += 31.0  # the last reply is older than the 30 s window
    assert ap.clock_sync().source == "timestamps"
    assert ap.clock_sync().offset_s == pytest.approx(95.010, abs=1e-3)


def test_a_reboot_forgets_the_timesync_samples() -> None:
    ap, clock = adapter()
    flying(ap, clock, boot_ms=60_000, n=5)
    round_trip(ap, clock, clock.t_s - 60.2, 0.001, 0.001)
    assert ap.clock_sync().source == "timesync"
    for k in range(3):
        ap._handle(sent(attitude(100 + 20 * k)))
        clock.t_s += 0.02
    assert ap.counters()["reboots"] == 1
    assert ap.clock_sync().source == "timestamps"


def test_vehicle_clock_needs_no_offset() -> None:
    clock = Clock()
    ap = MavlinkAutopilot._detached(MavlinkConfig(clock="vehicle"), monotonic=clock)
    ap._handle(sent(heartbeat()))
    round_trip(ap, clock, 95.0, 0.001, 0.001)
    assert ap.clock_sync().source == "none" and ap._boot_from_local(3.0) == 3.0


@settings(derandomize=True, deadline=None, max_examples=60)
@given(offset_s=st.floats(-1e5, 99.0), legs=st.lists(
    st.tuples(st.floats(0.0, 0.3), st.floats(0.0, 0.3)), min_size=1, max_size=12))
def test_timesync_error_is_at_most_half_the_chosen_round_trip(
        offset_s: float, legs: list[tuple[float, float]]) -> None:
    ap, clock = adapter()
    for out_s, back_s in legs:
        round_trip(ap, clock, offset_s, out_s, back_s)
        clock.t_s += 0.5
    sync = ap.clock_sync()
    assert sync.source == "timesync" and sync.offset_s is not None and sync.rtt_s is not None
    kept = legs[-10:]  # the window
    assert sync.rtt_s == pytest.approx(min(a + b for a, b in kept), abs=1e-6)
    assert abs(sync.offset_s - offset_s) <= sync.rtt_s / 2 + 1e-6
