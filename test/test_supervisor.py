"""The bridge's flight supervisor, ROS-free, on an injected clock: every transition, and its deadlines."""

import math

import pytest

from uav_landing.drivers.params import BridgeParams
from uav_landing.drivers.supervisor import CLIMB, DESCEND, FLYING, HOVER, HOVER_U, LAND, MOTORS_OFF, Supervisor
from uav_landing.params import build

# Binary-exact times and settings, so that an edge is the edge.
T, L, CLIMB_V, CLIMB_S = 0.25, 1.0, 0.25, 0.5
U = (0.5, 0.125, -0.25, 0.0625)


class Clock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


@pytest.fixture
def clock():
    return Clock()


def make(clock, **kw):
    args = dict(command_timeout_s=T, lost_timeout_s=L, climb_speed_mps=CLIMB_V, climb_s=CLIMB_S, motors_off="reset")
    args.update(kw)
    return Supervisor(clock=clock, **args)


def flying(clock, status="LANDING"):
    """A supervisor flying U under a controller in ``status``."""
    s = make(clock)
    s.command(U)
    d = s.status(status)
    assert d.state == FLYING and d.u_q == U and s.flying
    return s


def test_starts_hovering_and_flies_the_first_command(clock):
    s = make(clock)
    d = s.update()
    assert (d.state, d.u_q, d.events, d.reason) == (HOVER, HOVER_U, (), "no command yet")
    assert s.next_deadline() is None  # never flown: nothing escalates
    clock.t += 60.0
    assert s.update().state == HOVER  # waits for its controller for ever
    d = s.command(U)
    assert (d.state, d.u_q) == (FLYING, U)
    assert s.next_deadline() == clock.t + T  # the command watchdog


def test_commands_missing_hover_at_exactly_the_timeout_and_fly_again(clock):
    s = make(clock)
    s.command(U)
    t0 = clock.t
    clock.t = t0 + T - 2 ** -10
    assert s.update().state == FLYING
    clock.t = t0 + T
    d = s.update()
    assert (d.state, d.u_q, d.reason) == (HOVER, HOVER_U, "commands missing for 0.25 s")
    assert s.since == t0 + T
    assert s.next_deadline() is None  # not flying: the hover does not escalate (the IDLE hold)
    clock.t += 5.0
    assert s.update().state == HOVER
    d = s.command(U)
    assert (d.state, d.u_q, d.reason) == (FLYING, U, "commands fresh")


def test_a_late_evaluation_dates_the_hover_from_its_deadline(clock):
    s = flying(clock)
    t0 = clock.t
    clock.t = t0 + T + 0.125  # a caller that looked late: the hover still began at the deadline
    assert s.update().state == HOVER and s.since == t0 + T
    assert s.next_deadline() == t0 + T + L


def test_commands_missing_while_flying_hover_then_climb_then_land(clock):
    s = flying(clock)
    t0 = clock.t
    assert s.next_deadline() == t0 + T
    clock.t = t0 + T
    assert s.update().state == HOVER
    assert s.next_deadline() == t0 + T + L
    s.status("LANDING")  # the status alone does not keep it flying
    clock.t = t0 + T + L - 2 ** -10
    assert s.update().state == HOVER
    clock.t = t0 + T + L
    d = s.update()
    assert (d.state, d.phase, d.u_q, d.events) == (LAND, CLIMB, (CLIMB_V, 0.0, 0.0, 0.0), ())
    assert d.reason == ("lost, hovering for 1 s: commands missing for 0.25 s, "
                        "status silent for 0.25 s in LANDING") and s.latched
    assert s.next_deadline() == t0 + T + L + CLIMB_S
    clock.t = t0 + T + L + CLIMB_S - 2 ** -10
    assert s.update().u_q == (CLIMB_V, 0.0, 0.0, 0.0)
    clock.t = t0 + T + L + CLIMB_S
    d = s.update()
    assert (d.state, d.phase, d.u_q, d.events) == (LAND, DESCEND, HOVER_U, ("land",))
    assert s.next_deadline() is None
    clock.t += 10.0
    assert s.update().events == ()  # the land goes out once


def test_status_silent_while_flying_hovers_then_lands(clock):
    s = flying(clock)
    t0 = clock.t
    for _ in range(8):  # commands keep coming, the status does not
        clock.t += 0.125
        d = s.command(U)
        if clock.t < t0 + T:
            assert d.state == FLYING
    assert clock.t == t0 + 1.0
    assert s.state == HOVER and s.reason == "status silent for 0.25 s in LANDING" and s.since == t0 + T
    assert s.next_deadline() == t0 + T + L
    clock.t = t0 + T + L
    assert s.command(U).state == LAND


def test_the_controller_hovering_in_flight_lands_after_the_lost_timeout(clock):
    """An estimator lost: the controller sends its own hover (all zero) and keeps saying LANDING."""
    s = flying(clock)
    clock.t += 0.125
    t1 = clock.t
    d = s.command(HOVER_U)
    assert (d.state, d.reason) == (HOVER, "the controller hovers in LANDING") and s.since == t1
    for _ in range(7):
        clock.t += 0.125
        assert s.command(HOVER_U).state == HOVER
        assert s.status("LANDING").state == HOVER
    assert clock.t == t1 + 0.875 and s.next_deadline() == t1 + L
    clock.t = t1 + L
    d = s.update()
    assert d.state == LAND and "the controller hovers" in d.reason


def test_a_brief_hover_of_the_controller_flies_on(clock):
    """Its first flying tick sends hover: that is no loss."""
    s = make(clock)
    for _ in range(5):  # the IDLE hold: all-zero commands fly (they are the hover), nothing escalates
        s.command(HOVER_U)
        s.status("IDLE")
        clock.t += 0.125
    assert s.state == FLYING and s.next_deadline() == clock.t - 0.125 + T
    s.command(HOVER_U)
    assert s.status("APPROACH").state == HOVER  # armed now: the controller's own hover
    assert s.next_deadline() == clock.t + L  # counted from when it began flying, not from the hold
    clock.t += 0.125
    assert s.command(U).state == FLYING and s.status("APPROACH").state == FLYING


def test_the_hover_counts_from_its_first_reason_while_reasons_change(clock):
    s = flying(clock)
    t0 = clock.t
    clock.t = t0 + T
    assert s.update().state == HOVER  # commands missing
    clock.t = t0 + 0.5
    s.status("LANDING")
    assert s.command(HOVER_U).state == HOVER  # back, but hovering: still the same hover
    assert s.next_deadline() == t0 + T + L
    clock.t = t0 + T + L
    assert s.update().state == LAND


def test_complete_cuts_the_motors_once_and_latches(clock):
    s = flying(clock)
    d = s.status("COMPLETE")
    assert (d.state, d.u_q, d.events) == (MOTORS_OFF, HOVER_U, ("reset",)) and s.latched
    assert s.next_deadline() is None
    for status in ("COMPLETE", "APPROACH", "ABORT"):
        assert s.status(status).events == ()
        assert s.command(U) .u_q == HOVER_U
    clock.t += 5.0
    assert s.update().state == MOTORS_OFF


def test_complete_by_land_and_without_a_flight(clock):
    s = make(clock, motors_off="land")
    d = s.status("COMPLETE")
    assert (d.state, d.events) == (MOTORS_OFF, ("land",)) and "by land" in d.reason


def test_abort_climbs_then_lands_and_latches(clock):
    s = flying(clock, "APPROACH")
    t0 = clock.t
    d = s.status("ABORT")
    assert (d.state, d.phase, d.u_q, d.reason) == (LAND, CLIMB, (CLIMB_V, 0.0, 0.0, 0.0), "controller ABORT")
    assert not s.flying
    clock.t = t0 + 0.125
    assert s.status("COMPLETE").state == LAND  # no motors off mid-climb
    assert s.status("APPROACH").state == LAND and s.command(U).u_q == (CLIMB_V, 0.0, 0.0, 0.0)
    clock.t = t0 + CLIMB_S
    d = s.update()
    assert d.events == ("land",) and d.phase == DESCEND
    clock.t += 1.0
    d = s.command(U)
    assert (d.state, d.u_q, d.events) == (LAND, HOVER_U, ())  # a fresh command after LAND does not fly


def test_no_climb_lands_at_once(clock):
    s = make(clock, climb_s=0.0)
    s.command(U)
    d = s.status("ABORT")
    assert (d.state, d.phase, d.events, d.u_q) == (LAND, DESCEND, ("land",), HOVER_U)


def test_abort_before_any_flight_lands_too(clock):
    d = make(clock).status("ABORT")
    assert (d.state, d.phase) == (LAND, CLIMB)


def test_a_controller_that_flies_but_never_commands_lands(clock):
    s = make(clock)
    t0 = clock.t
    assert s.status("APPROACH").state == HOVER
    assert s.next_deadline() == t0 + L
    clock.t = t0 + L
    assert s.update().state == LAND


def test_leaving_flight_disarms(clock):
    s = flying(clock)
    s.status("IDLE")
    assert not s.flying
    clock.t += 5.0
    assert s.update().state == HOVER and s.next_deadline() is None


def test_the_clock_running_backwards_hovers_now_and_lands_later(clock):
    s = flying(clock)
    clock.t -= 50.0  # a restarted simulation
    t0 = clock.t
    d = s.update()
    assert d.state == HOVER and s.since == t0
    assert s.next_deadline() == t0 + L
    clock.t = t0 + L
    assert s.update().state == LAND


def test_the_clock_running_backwards_without_a_flight_recovers_on_a_command(clock):
    s = make(clock)
    s.command(U)
    clock.t = 1.0
    assert s.update().state == HOVER
    assert s.command(U).state == FLYING


def test_live_settings_move_the_deadlines(clock):
    s = flying(clock)
    t0 = clock.t
    s.configure(command_timeout_s=0.5, lost_timeout_s=2.0, climb_speed_mps=0.5, climb_s=0.25, motors_off="land")
    assert s.next_deadline() == t0 + 0.5
    clock.t = t0 + 0.5
    assert s.update().state == HOVER and s.next_deadline() == t0 + 2.5
    with pytest.raises(ValueError):
        s.configure(command_timeout_s=0.0, lost_timeout_s=1.0, climb_speed_mps=0.3, climb_s=1.0, motors_off="reset")
    with pytest.raises(ValueError):
        s.configure(command_timeout_s=0.3, lost_timeout_s=1.0, climb_speed_mps=0.3, climb_s=1.0, motors_off="cut")


def test_non_finite_commands_are_refused(clock):
    s = make(clock)
    for bad in ((math.nan, 0, 0, 0), (0.0, 0.0, 0.0)):
        with pytest.raises(ValueError):
            s.command(bad)
    assert s.state == HOVER


def test_status_is_case_and_space_insensitive(clock):
    s = make(clock)
    s.command(U)
    assert s.status(" landing\n").state == FLYING and s.flying and s.controller_status == "LANDING"


def test_from_the_bridge_schema_defaults():
    p = build(BridgeParams, {})
    assert (p.lost_timeout_s, p.climb_speed_mps, p.climb_s) == (1.0, 0.3, 1.0)
    s = Supervisor.from_params(p, clock=Clock())
    assert (s.command_timeout_s, s.lost_timeout_s, s.climb_speed_mps, s.climb_s, s.motors_off) == (
        0.3, 1.0, 0.3, 1.0, "reset")


def test_ages(clock):
    s = make(clock)
    assert s.command_age() == math.inf and s.status_age() == math.inf
    s.command(U)
    s.status("IDLE")
    clock.t += 0.5
    assert s.command_age() == 0.5 and s.status_age() == 0.5
