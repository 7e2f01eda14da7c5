"""The mode machine on its own: every transition, in microseconds, no processes."""

from __future__ import annotations

import math

import pytest

from exoctl.core.modes import Action, Drive, Facts, Mode, ModeMachine, Request, StopRules, Verdict

RULES = StopRules(
    blend_bound_s=5.0,
    release_below_nm=(1.0, 1.0),
    release_after_s=0.5,
    shutdown_hold_s=2.0,
    ramp_down_s=0.05,
    idle_drive=Drive.DAMP,
    fault_drive=Drive.DAMP,
    estop_drive=Drive.ZERO,
)


class Driver:
    """Steps a machine through time with the facts a test sets."""

    def __init__(self, rules: StopRules = RULES) -> None:
        self.m = ModeMachine(rules)
        self.t = 0.0
        self.facts = Facts(t_s=0.0, estimate_valid=True)
        self.answers: dict[int, dict] = {}
        self.events: list[str] = []
        self.actions: list[Action] = []
        self._id = 0

    def cycle(self, *requests: Request, dt: float = 0.001, **facts):
        for k, v in facts.items():
            setattr(self.facts, k, v)
        self.facts.t_s = self.t
        d = self.m.begin()
        for r in requests:
            self.m.handle(r, self.facts)
        d = self.m.update(self.facts)
        self.facts.verdict = None
        self.answers.update({rid: body for rid, body in d.answers})
        self.events += [msg for _, msg in d.events]
        self.actions += [a for a, _ in d.actions]
        self.t += dt
        return d

    def req(self, kind: str, payload=None, by: str = "test") -> Request:
        self._id += 1
        return Request(kind, payload, by, self._id)

    def run_until(self, pred, seconds: float, **facts):
        for _ in range(int(seconds / 0.001)):
            d = self.cycle(**facts)
            if pred(d):
                return d
        raise AssertionError(f"not within {seconds} s: mode {self.m.mode}, note {self.m.note!r}")


def walking(machine: Driver) -> Driver:
    r = machine.req("start")
    d = machine.cycle(r)
    assert d.mode == Mode.ACTIVE and machine.answers[r.id]["ok"] and Action.START in machine.actions
    return machine


def test_start_walks_in_the_parameters_mode_or_the_one_asked() -> None:
    m = walking(Driver())
    assert m.m.mode == Mode.ACTIVE and m.cycle().drive == Drive.CONTROL
    m2 = Driver()
    r = m2.req("start", "passive")
    assert m2.cycle(r).mode == Mode.PASSIVE


@pytest.mark.parametrize(
    "facts, reason",
    [
        (
            {"out_of_motor_mode": "knee motor 2 is not in motor mode: run exoctl reset"},
            "knee motor 2 is not in motor mode: run exoctl reset",
        ),
        ({"start_blocker": "knee at 1.62 rad, outside [-0.45, 1.50] rad"}, "cannot start: knee at 1.62 rad"),
    ],
)
def test_start_is_refused_with_the_reason_and_nothing_moves(facts, reason) -> None:
    m = Driver()
    r = m.req("start")
    d = m.cycle(r, **facts)
    assert d.mode == Mode.IDLE and not m.answers[r.id]["ok"] and reason in m.answers[r.id]["error"]
    assert Action.START not in m.actions and d.drive == Drive.DAMP


def test_a_fault_latches_until_a_reset_that_enters_motor_mode() -> None:
    m = walking(Driver())
    d = m.cycle(verdict=Verdict("velocity limit: knee |6.31| rad/s > 6.00 rad/s", "velocity"))
    assert d.mode == Mode.FAULT and d.drive == Drive.DAMP and d.scale == 0.0 and Action.HOLD in m.actions
    # a second problem does not replace the first cause
    m.cycle(verdict=Verdict("tracking error", "tracking"))
    assert m.m.fault.kind == "velocity" and len(m.m.faults) == 1
    r = m.req("start")
    m.cycle(r)
    assert not m.answers[r.id]["ok"] and "reset first" in m.answers[r.id]["error"]
    # reset while a motor is still silent: refused, still latched
    r = m.req("reset")
    m.cycle(r, reset_blocker="knee motor 2 silent 120 ms")
    assert not m.answers[r.id]["ok"] and "knee motor 2 silent" in m.answers[r.id]["error"]
    assert m.m.mode == Mode.FAULT
    # reset once it answers: motor mode entered again, then idle
    r = m.req("reset")
    m.actions.clear()
    d = m.cycle(r, reset_blocker=None, motors_entered=False)
    assert Action.ENTER_MOTOR_MODE in m.actions and r.id not in m.answers and d.mode == Mode.FAULT
    d = m.cycle(motors_entered=True)
    assert d.mode == Mode.IDLE and m.answers[r.id]["ok"] and m.m.fault is None
    assert Action.RESET_OBSERVER in m.actions


def test_a_reset_whose_drivers_never_answer_is_refused_after_its_window() -> None:
    m = walking(Driver())
    m.cycle(verdict=Verdict("feedback timeout: knee", "feedback"))
    r = m.req("reset")
    m.cycle(r, motors_entered=False)
    m.run_until(lambda d: r.id in m.answers, 1.0, motors_entered=False)
    assert not m.answers[r.id]["ok"] and "enter-motor-mode" in m.answers[r.id]["error"]
    assert m.m.mode == Mode.FAULT


def test_reset_in_idle_enters_motor_mode_for_a_driver_that_restarted() -> None:
    m = Driver()
    r = m.req("reset")
    m.cycle(r, out_of_motor_mode="knee motor 2 is not in motor mode: run exoctl reset")
    assert Action.ENTER_MOTOR_MODE in m.actions
    m.cycle(motors_entered=True, out_of_motor_mode=None)
    assert m.answers[r.id] == {"ok": True, "mode": "idle", "note": "motor mode entered"}
    r = m.req("reset")
    m.cycle(r)
    assert m.answers[r.id]["note"] == "nothing to reset"


def test_estop_acts_at_once_from_any_mode_and_keeps_its_first_cause() -> None:
    for setup in ("idle", "walking", "holding"):
        m = Driver()
        if setup != "idle":
            walking(m)
        if setup == "holding":
            m.cycle(m.req("stop"))
            m.cycle(stop_settled=True, estimate_nm=(3.0, 0.0))
            assert m.m.mode == Mode.HOLDING
        d = m.cycle(m.req("estop", by="therapist"))
        assert d.mode == Mode.ESTOP and d.drive == Drive.ZERO and "e-stop by therapist" in m.m.fault.cause
        m.cycle(m.req("estop", by="someone else"))
        assert "therapist" in m.m.fault.cause


def holding(estimate=(0.2, -2.7)) -> Driver:
    m = walking(Driver())
    r = m.req("stop")
    d = m.cycle(r)
    assert d.mode == Mode.STOPPING and Action.STOP_GAIT in m.actions
    assert m.cycle(stop_settled=False).drive == Drive.CONTROL  # the blend: still the controller
    d = m.cycle(stop_settled=True, estimate_nm=estimate)
    assert d.mode == Mode.HOLDING and d.drive == Drive.CONTROL and d.scale == 1.0
    return m


def test_a_stop_blends_then_holds_while_the_patient_pushes_then_releases_into_damping() -> None:
    m = holding()
    for _ in range(3000):  # the patient keeps pushing: it holds, as long as that lasts
        d = m.cycle(estimate_nm=(0.2, -2.7))
        assert d.mode == Mode.HOLDING and d.scale == 1.0
    assert m.m.stop_phase == "hold" and "holding until" in m.m.note
    # the push ends: after release_after_s below the threshold, the torque ramps into damping
    t_calm = m.t
    d = m.run_until(lambda d: d.releasing, 1.0, estimate_nm=(0.1, 0.3), estimate_valid=True)
    assert m.t - t_calm == pytest.approx(RULES.release_after_s, abs=0.003)
    scales = [d.scale]
    while d.mode == Mode.HOLDING:
        d = m.cycle()
        scales.append(d.scale)
    assert all(a >= b for a, b in zip(scales, scales[1:])) and scales[0] > 0.9
    assert d.mode == Mode.IDLE and d.drive == Drive.DAMP and Action.HOLD in m.actions
    assert any("released into damping" in e for e in m.events)


def test_holding_counts_calm_through_single_invalid_cycles_not_through_long_gaps() -> None:
    m = holding()
    for _ in range(1000):  # an invalid estimate is never calm
        assert m.cycle(estimate_nm=(0.0, 0.0), estimate_valid=False).mode == Mode.HOLDING
    # calm, with one cycle in 20 invalid (a late reply): released on time all the same
    t_calm = m.t
    for i in range(2000):
        d = m.cycle(estimate_nm=(0.1, 0.3), estimate_valid=i % 20 != 7)
        if d.releasing:
            break
    assert m.t - t_calm == pytest.approx(RULES.release_after_s, abs=0.003)
    # a stretch of invalid cycles longer than INVALID_RESETS_S starts the count over
    m2 = holding()
    for _ in range(300):
        m2.cycle(estimate_nm=(0.1, 0.3), estimate_valid=True)
    for _ in range(int(ModeMachine.INVALID_RESETS_S / 0.001) + 10):
        m2.cycle(estimate_nm=(0.0, 0.0), estimate_valid=False)
    t_again = m2.t
    m2.run_until(lambda d: d.releasing, 1.0, estimate_nm=(0.1, 0.3), estimate_valid=True)
    assert m2.t - t_again == pytest.approx(RULES.release_after_s, abs=0.003)


def test_stop_release_releases_at_once_when_holding_and_after_the_blend_when_stopping() -> None:
    m = walking(Driver())
    m.cycle(m.req("stop"))
    m.cycle(stop_settled=True, estimate_nm=(3.0, 3.0))
    r = m.req("stop", {"release": True}, by="therapist")
    d = m.cycle(r)
    assert d.releasing and m.answers[r.id]["ok"]
    m.run_until(lambda d: d.mode == Mode.IDLE, 0.2)
    m2 = walking(Driver())
    m2.cycle(m2.req("stop", {"release": True}))
    assert m2.cycle(stop_settled=False).mode == Mode.STOPPING
    d = m2.cycle(stop_settled=True, estimate_nm=(3.0, 3.0))
    assert d.releasing


def test_shutdown_holds_at_most_its_bound_then_releases_and_finishes() -> None:
    m = walking(Driver())
    m.cycle(m.req("shutdown", by="SIGTERM"))
    assert m.m.mode == Mode.STOPPING and m.m.exiting
    m.cycle(stop_settled=True, estimate_nm=(4.0, 4.0))
    t_hold = m.t
    d = m.run_until(lambda d: d.finished, 5.0, estimate_nm=(4.0, 4.0))
    assert m.t - t_hold == pytest.approx(RULES.shutdown_hold_s + RULES.ramp_down_s, abs=0.005)
    assert d.drive == Drive.DAMP  # the last command of the session is the damping, not torque
    assert any("still pushing" in e for e in m.events)


def test_shutdown_when_idle_or_latched_finishes_at_once_and_refuses_starts() -> None:
    m = Driver()
    d = m.cycle(m.req("shutdown", by="SIGTERM"))
    assert d.finished and d.drive == Drive.DAMP
    m2 = walking(Driver())
    m2.cycle(verdict=Verdict("x", "position"))
    assert m2.cycle(m2.req("shutdown")).finished
    m3 = Driver()
    m3.cycle(m3.req("shutdown"))
    r = m3.req("start")
    m3.cycle(r)
    assert m3.answers[r.id]["error"] == "shutting down"


def test_a_fault_while_holding_ends_the_hold_and_a_fault_while_exiting_finishes() -> None:
    m = walking(Driver())
    m.cycle(m.req("shutdown"))
    m.cycle(stop_settled=True, estimate_nm=(4.0, 4.0))
    d = m.cycle(verdict=Verdict("tracking error: hip", "tracking"))
    assert d.mode == Mode.FAULT and d.finished and d.drive == Drive.DAMP


def test_a_walk_mode_change_switches_a_walk_and_nothing_else() -> None:
    m = walking(Driver())
    m.m.set_walk_mode(Mode.PASSIVE, "mode parameter changed")
    assert m.m.mode == Mode.PASSIVE
    m.cycle(m.req("stop"))
    m.m.set_walk_mode(Mode.ACTIVE, "mode parameter changed")
    assert m.m.mode == Mode.STOPPING


def test_the_blend_is_bounded_even_if_it_never_settles() -> None:
    m = walking(Driver())
    m.cycle(m.req("stop"))
    t0 = m.t
    m.run_until(lambda d: d.mode == Mode.HOLDING, 10.0, stop_settled=False)
    assert m.t - t0 == pytest.approx(RULES.blend_bound_s, abs=0.003)


def test_a_hold_bound_for_operator_stops_when_configured() -> None:
    rules = StopRules(**{**RULES.__dict__, "hold_max_s": 1.0})
    m = walking(Driver(rules))
    m.cycle(m.req("stop"))
    m.cycle(stop_settled=True, estimate_nm=(4.0, 4.0))
    t0 = m.t
    m.run_until(lambda d: d.releasing, 3.0, estimate_nm=(4.0, 4.0))
    assert m.t - t0 == pytest.approx(1.0, abs=0.003)
    assert math.isinf(RULES.hold_max_s)


def test_a_stop_nobody_can_release_holds_at_most_the_shutdown_bound_then_idles() -> None:
    m = walking(Driver())
    m.cycle(m.req("stop", {"bounded": "no interface"}, by="exoctld"))
    m.cycle(stop_settled=True, estimate_nm=(4.0, 4.0))
    t0 = m.t
    d = m.run_until(lambda d: d.mode == Mode.IDLE, 5.0, estimate_nm=(4.0, 4.0))
    assert m.t - t0 == pytest.approx(RULES.shutdown_hold_s + RULES.ramp_down_s, abs=0.005)
    assert not d.finished and any("no interface: held 2 s" in e for e in m.events), m.events


def test_a_calm_estimate_that_keeps_going_invalid_is_released_as_such_not_as_a_push() -> None:
    m = walking(Driver())
    m.cycle(m.req("shutdown", by="SIGTERM"))
    m.cycle(stop_settled=True, estimate_nm=(0.1, 0.1))
    t_hold = m.t
    for i in range(int(2 * RULES.shutdown_hold_s / 0.001)):  # calm, invalid 0.1 s of every 0.3 s (late replies)
        if m.cycle(estimate_nm=(-0.3, 0.1), estimate_valid=i % 300 >= 100).releasing:
            break
    assert m.t - t_hold == pytest.approx(RULES.shutdown_hold_s, abs=0.005)  # the bound, never the calm
    (released,) = [e for e in m.events if "releasing into damping" in e]
    assert "never valid and calm for 0.5 s" in released and "-0.3 / +0.1 N·m" in released
    assert "still pushing" not in released
