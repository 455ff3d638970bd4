"""Stateful property test of the safety supervisor: random sensor streams, commands, settings
changes, resets and NaN/inf injections, checked against a small model of what must happen; run
against the reference supervisor and the compiled kernel's."""

from __future__ import annotations

import math

from hypothesis import event, given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from kneebrace.conventions import PAM_MAX_FORCE_N
from kneebrace.kernel import KernelSupervisor
from kneebrace.reference_supervisor import SafetySupervisor
from kneebrace.safety import (
    FAULT_KINDS,
    MAX_SLEW_RATE_N_PER_S,
    Measurement,
    SafetyLimits,
    SoftLimits,
    SupervisedCommand,
)
from tests.kneebrace.test_safety import CI_SETTINGS, DT_S, check_step

_NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
_COMMAND = st.one_of(
    st.floats(-100.0, 200.0),
    st.floats(allow_nan=False, allow_infinity=False),  # huge and tiny magnitudes
    st.sampled_from([0.0, PAM_MAX_FORCE_N, -0.0, 1e300, 10**400, -(10**400)]),
)


def _finite(value: float) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an int too large for a float
        return False


_SETTING = st.one_of(
    st.floats(-10.0, 10_000.0), _NON_FINITE, st.sampled_from([0.0, 80.0, 80.0001, 1280.0])
)
_SOFT = st.sampled_from(
    [
        None,
        SoftLimits.from_points([(0, 4.0, 6.0), (90, 13.0, 20.0)]),
        SoftLimits.from_points([(30, -1.0, None)], ap_gain_n=80.0, ap_length_mm=0.05),
        SoftLimits.from_points([(60, None, 0.0)], restraint_time_constant_s=0.0),
    ]
)


class SupervisorMachine(RuleBasedStateMachine):
    supervisor_type: type = SafetySupervisor

    @initialize(
        watchdog=st.integers(1, 8),
        rise=st.floats(80.0, MAX_SLEW_RATE_N_PER_S),
        fall=st.floats(80.0, MAX_SLEW_RATE_N_PER_S),
        f_max=st.floats(1.0, PAM_MAX_FORCE_N),
        soft=_SOFT,
    )
    def start(self, watchdog, rise, fall, f_max, soft) -> None:
        self.sup = self.supervisor_type(
            SafetyLimits(
                f_max_n=f_max,
                rise_rate_n_per_s=rise,
                fall_rate_n_per_s=fall,
                fault_ramp_rate_n_per_s=fall,
                watchdog_samples=watchdog,
                soft_limits=soft,
            ),
            dt_s=DT_S,
        )
        self.prev = (0.0, 0.0)
        self.seq = 0
        self.reading = (30.0, 1.0, 0.0)
        self.stale = 0  # model of the watchdog counter
        self.last_seq: int | None = None
        self.last_seen: tuple[object, ...] | None = None
        self.inputs_valid = False

    # -- one sample ---------------------------------------------------------------------
    def _model_freshness(self, m: Measurement | None) -> tuple[bool, bool]:
        """(fresh, finite) as the spec defines them; updates the model's last-seen reading."""
        if m is None:
            return False, True
        values = (m.time_s, m.flexion_deg, m.ap_displacement_mm, m.ie_rotation_deg)
        if not all(math.isfinite(v) for v in values if v is not None):
            return False, False
        assert m.sequence is not None  # every rule numbers its samples
        seq_stuck = self.last_seq is not None and m.sequence <= self.last_seq
        channels = values[1:]
        same = self.sup.limits.watchdog_identical_values and channels == self.last_seen
        self.last_seq = m.sequence if self.last_seq is None else max(self.last_seq, m.sequence)
        self.last_seen = channels
        return not (seq_stuck or same or None in channels), True

    def _step(self, medial: float, lateral: float, m: Measurement | None) -> None:
        limits = self.sup.limits
        was_faulted = self.sup.fault is not None
        fresh, finite = self._model_freshness(m)
        out = self.sup.step(medial, lateral, m)
        assert isinstance(out, SupervisedCommand)
        check_step(self.prev, out, limits)
        cmd_finite = _finite(medial) and _finite(lateral)
        self.stale = 0 if fresh and finite else self.stale + (1 if finite else 0)
        self.inputs_valid = cmd_finite and fresh and finite
        if not (cmd_finite and finite) or self.stale >= limits.watchdog_samples or was_faulted:
            assert out.fault is not None  # latched
        if was_faulted:  # ramps down only, whatever is commanded
            assert out.medial_n <= self.prev[0] and out.lateral_n <= self.prev[1]
        self.prev = (out.medial_n, out.lateral_n)

    def _measurement(self, flexion: float, ap: float, ie: float) -> Measurement:
        self.seq += 1
        self.reading = (flexion, ap, ie)
        return Measurement(self.seq, self.seq * DT_S, flexion, ap, ie)

    @rule(
        medial=_COMMAND,
        lateral=_COMMAND,
        flexion=st.floats(0.0, 90.0),
        ap=st.floats(-20.0, 40.0),
        ie=st.floats(-30.0, 40.0),
    )
    def new_sample(self, medial, lateral, flexion, ap, ie) -> None:
        self._step(medial, lateral, self._measurement(flexion, ap, ie))

    @rule(medial=_COMMAND, lateral=_COMMAND, noise=st.floats(-0.5, 0.5).filter(bool))
    def noisy_sample(self, medial, lateral, noise) -> None:
        flexion, ap, ie = self.reading
        self._step(medial, lateral, self._measurement(flexion, ap + noise, ie - noise))

    @rule(medial=_COMMAND, lateral=_COMMAND)
    def missing_sample(self, medial, lateral) -> None:
        self._step(medial, lateral, None)

    @rule(medial=_COMMAND, lateral=_COMMAND, same_seq=st.booleans())
    def frozen_sample(self, medial, lateral, same_seq) -> None:
        seen_before = self.last_seen is not None
        flexion, ap, ie = self.reading
        if same_seq and self.last_seq is not None:  # stuck counter, moving values
            m = Measurement(self.last_seq, self.seq * DT_S, flexion, ap + 0.01, ie)
            self.reading = (flexion, ap + 0.01, ie)
        else:  # counter runs, values frozen
            m = self._measurement(flexion, ap, ie)
        stale_before = self.stale
        self._step(medial, lateral, m)
        if seen_before and self.last_seen == m.values()[1:]:
            assert self.stale == stale_before + 1  # the rule did freeze the sensor

    @rule(medial=_COMMAND, lateral=_COMMAND, bad=_NON_FINITE, channel=st.integers(0, 3))
    def non_finite_sensor(self, medial, lateral, bad, channel) -> None:
        values = [self.seq * DT_S, *self.reading]
        values[channel] = bad
        self.seq += 1
        self._step(medial, lateral, Measurement(self.seq, *values))

    @rule(bad=_NON_FINITE, other=_COMMAND, medial_side=st.booleans())
    def non_finite_command(self, bad, other, medial_side) -> None:
        flexion, ap, ie = self.reading
        medial, lateral = (bad, other) if medial_side else (other, bad)
        self._step(medial, lateral, self._measurement(flexion, ap + 1e-3, ie))

    # -- clinician actions ----------------------------------------------------------------
    @rule(field=st.sampled_from(["f_max_n", "rise_rate_n_per_s", "fall_rate_n_per_s"]), v=_SETTING)
    def change_setting(self, field, v) -> None:
        before, was_faulted = self.sup.limits, self.sup.fault is not None
        try:
            SafetyLimits(**{**before.as_dict(), "soft_limits": before.soft_limits, field: v})
            valid = True
        except ValueError:
            valid = False
        try:
            after = self.sup.update_limits({field: v})
        except ValueError:
            assert not valid
            assert self.sup.limits is before  # refused settings change nothing
            assert (self.sup.fault is not None) == (was_faulted or not math.isfinite(v))
        else:
            assert valid and getattr(after, field) == v and self.sup.limits is after

    @rule(watchdog=st.integers(-2, 12), soft=_SOFT)
    def change_watchdog_and_soft_limits(self, watchdog, soft) -> None:
        before = self.sup.limits
        try:
            self.sup.update_limits({"watchdog_samples": watchdog, "soft_limits": soft})
        except ValueError:
            assert watchdog < 1 and self.sup.limits is before

    @precondition(lambda self: self.sup.fault is not None)
    @rule()
    def reset(self) -> None:
        assert self.sup.reset() == self.inputs_valid
        assert (self.sup.fault is None) == self.inputs_valid

    @invariant()
    def status_is_consistent(self) -> None:
        status = self.sup.status()
        assert (status["medial_n"], status["lateral_n"]) == self.prev
        assert status["stale_samples"] == self.stale
        assert self.sup.fault is None or self.sup.fault.kind in FAULT_KINDS
        kinds = {e["kind"] for e in self.sup.fault_log() if e["severity"] == "fault"}
        assert kinds <= set(FAULT_KINDS)
        assert len(self.sup.fault_log()) <= 2 * 1000  # two bounded logs (faults, limits)


class KernelSupervisorMachine(SupervisorMachine):
    supervisor_type = KernelSupervisor


TestSupervisorMachine = SupervisorMachine.TestCase
TestKernelSupervisorMachine = KernelSupervisorMachine.TestCase
for _case in (TestSupervisorMachine, TestKernelSupervisorMachine):
    _case.settings = settings(max_examples=400, stateful_step_count=30, **CI_SETTINGS)


_JUNK = st.one_of(st.floats(), st.sampled_from([True, None, "80", 1e400, -1]))


def _setting(near: st.SearchStrategy[object]) -> st.SearchStrategy[object]:
    """Mostly (4 in 5) values around the valid range, so that changes get accepted; some junk."""
    return st.integers(0, 4).flatmap(lambda i: _JUNK if i == 0 else near)


@settings(max_examples=3500, **CI_SETTINGS)
@given(
    values=st.fixed_dictionaries(
        {},
        optional={
            "f_max_n": _setting(st.floats(0.0, 85.0)),
            "rise_rate_n_per_s": _setting(st.floats(70.0, 5200.0)),
            "fall_rate_n_per_s": _setting(st.floats(70.0, 5200.0)),
            "fault_ramp_rate_n_per_s": _setting(st.floats(70.0, 1300.0)),
            "watchdog_samples": _setting(st.integers(0, 1001)),
        },
    )
)
def test_settings_can_never_be_made_unsafe(supervisor_type, values) -> None:
    """Whatever a browser sends, accepted limits are finite and within the hardware range,
    and a refused change leaves the running supervisor's limits untouched."""
    sup = supervisor_type(SafetyLimits(), dt_s=DT_S)
    try:
        lim = sup.update_limits(values)
    except ValueError:
        event("refused")
        assert sup.limits == SafetyLimits()
        return
    event(f"accepted {len(values)} changed")
    assert 0.0 < lim.f_max_n <= PAM_MAX_FORCE_N
    for rate in (lim.rise_rate_n_per_s, lim.fall_rate_n_per_s, lim.fault_ramp_rate_n_per_s):
        assert 80.0 <= rate <= MAX_SLEW_RATE_N_PER_S
    assert lim.fault_ramp_rate_n_per_s <= lim.fall_rate_n_per_s
    assert isinstance(lim.watchdog_samples, int) and 1 <= lim.watchdog_samples <= 1000
    assert math.isfinite(lim.watchdog_bound_s(DT_S)) and lim.watchdog_bound_s(DT_S) <= 2.0
