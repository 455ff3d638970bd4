"""Compiled safety supervisor: limits, slew, faults, watchdog, soft limits (``docs/safety.md``).

Per sample and run, the same decisions, in the same order, as
:meth:`kneebrace.reference_supervisor.SafetySupervisor.step`:

* a command that is not a real number, or is NaN/inf, and a sensor reading that is NaN/inf
  latch a fault; the sensor watchdog latches one after ``watchdog_samples`` samples without
  fresh data (missing, a channel missing, a repeated sequence number or, optionally, identical
  values). A latched fault ramps both PAMs to zero at ``fault_ramp_rate``;
* otherwise the target is the command clipped to ``[0, f_max]`` plus the clinician's soft-limit
  restraint (thesis Sec. 2.4.2: ``G (exp(d / L) - 1 - d / L)`` past the limit, capped, through a
  first-order lag), and the output moves towards it by at most ``rise * dt`` up and
  ``fall * dt`` down;
* a lowered ``f_max`` is reached at the fall rate, never by a jump.

Limit conditions log an event when they start and when they end; a fault condition logs once
when it starts. Events go to two bounded rings per run (:mod:`kneebrace.kernel.events`). The
input encoding of the measurement (:data:`PRESENT` ...) is what the Python adapter
(:class:`kneebrace.kernel.live.KernelSupervisor`) or the closed loop derive from a reading.
"""

from __future__ import annotations

import math

from kneebrace.kernel._jit import FALSE, TRUE, bisect_right, code, kernel_function, py_max, py_min
from kneebrace.kernel.events import (
    BAD_SEQUENCE,
    BAD_VALUES,
    COMMAND_CLIPPED,
    F_MAX_RAMP,
    FAULT_LOG,
    FIRST_ACTIVE,
    FIVE_VALUES,
    INVALID_COMMAND,
    LIMIT_LOG,
    N_ACTIVE,
    N_FAULTS,
    NO_FAULT,
    NO_REASON,
    NO_VALUES,
    NON_FINITE_COMMAND,
    NON_FINITE_MEASUREMENT,
    ONE_VALUE,
    REC_KIND,
    REC_N_VALUES,
    REC_ORDINAL,
    REC_REASON,
    REC_SAMPLE,
    REC_TIME,
    REC_VALUES,
    RESET,
    RESET_REFUSED,
    SENSOR_STALE,
    SETTINGS_REJECTED,
    SLEW_LIMITED,
    SOFT_LIMIT_AP,
    TWO_VALUES,
    WATCHDOG_FROZEN,
    WATCHDOG_MISSING,
    WHY_CHANNEL_MISSING,
    WHY_NO_MEASUREMENT,
    WHY_NOT_A_MEASUREMENT,
    WHY_REPEATS,
)

__all__ = [
    "ABSENT",
    "AP",
    "IE",
    "NON_FINITE",
    "NON_INTEGER_SEQUENCE",
    "NOT_A_MEASUREMENT",
    "PRESENT",
    "check_commands",
    "check_measurement",
    "latch",
    "log_event",
    "reset_fault",
    "restraint",
    "restraint_force_n",
    "set_active",
    "soft_limit_at",
    "supervise",
    "targets",
]

#: How a measurement arrived (the adapter classifies Python objects; the loop its sensor model).
PRESENT = code(0)
ABSENT = code(1)
NOT_A_MEASUREMENT = code(2)
NON_FINITE = code(3)
NON_INTEGER_SEQUENCE = code(4)

AP = code(0)
IE = code(1)


# -- the event log -----------------------------------------------------------------------------


@kernel_function
def log_event(state, r, dt_s, kind, reason, n_values, v0, v1, v2, v3, v4, v5):
    """Append one event to run ``r``'s log (the ring of its severity); returns its ordinal."""
    ordinal = state.n_events[r]
    state.n_events[r] = ordinal + 1
    is_limit = FIRST_ACTIVE <= kind < SETTINGS_REJECTED  # limits and their ends
    ring = LIMIT_LOG if is_limit else FAULT_LOG
    capacity = state.log.shape[2]
    record = state.log[r, ring, state.log_written[r, ring] % capacity]
    state.log_written[r, ring] += 1
    k = state.sample_index[r]
    record[REC_ORDINAL] = ordinal
    record[REC_SAMPLE] = k
    record[REC_TIME] = k * dt_s
    record[REC_KIND] = kind
    record[REC_REASON] = reason
    record[REC_N_VALUES] = n_values
    values = record[REC_VALUES:]
    values[0] = v0
    values[1] = v1
    values[2] = v2
    values[3] = v3
    values[4] = v4
    values[5] = v5
    return ordinal


@kernel_function
def latch(state, r, dt_s, kind, reason, n_values, v0, v1, v2, v3, v4):
    """Latch fault ``kind`` (``SafetySupervisor._latch``): logged once while it persists, the
    first fault since the last reset is kept, and the soft-limit restraint is dropped."""
    if not state.faults_previous[r, kind]:
        log_event(state, r, dt_s, kind, reason, n_values, v0, v1, v2, v3, v4, 0.0)
    state.faults_now[r, kind] = True
    if state.fault_kind[r] == NO_FAULT:
        state.fault_kind[r] = kind
        state.fault_reason[r] = reason
        state.fault_sample_index[r] = state.sample_index[r]
        state.fault_time_s[r] = state.sample_index[r] * dt_s
        values = state.fault_values[r]
        values[0] = v0
        values[1] = v1
    state.restraint_n[r, AP] = 0.0
    state.restraint_n[r, IE] = 0.0


@kernel_function
def set_active(state, r, dt_s, kind, on, reason, n_values, v0, v1, v2):
    """Log a limit condition's start (severity "limit") or end (``<kind>_end``, "info")."""
    slot = kind - FIRST_ACTIVE
    if on and not state.active[r, slot]:
        state.active[r, slot] = True
        log_event(state, r, dt_s, kind, reason, n_values, v0, v1, v2, 0.0, 0.0, 0.0)
    elif not on and state.active[r, slot]:
        state.active[r, slot] = False
        log_event(state, r, dt_s, kind + N_ACTIVE, reason, n_values, v0, v1, v2, 0.0, 0.0, 0.0)


# -- input checks ------------------------------------------------------------------------------


@kernel_function
def check_commands(state, r, dt_s, medial_n, lateral_n, real):
    """``SafetySupervisor._check_commands``: ``real`` says both commands are real numbers."""
    if not real:
        latch(
            state,
            r,
            dt_s,
            INVALID_COMMAND,
            NO_REASON,
            TWO_VALUES,
            medial_n,
            lateral_n,
            0.0,
            0.0,
            0.0,
        )
        return False
    if not (math.isfinite(medial_n) and math.isfinite(lateral_n)):
        latch(
            state,
            r,
            dt_s,
            NON_FINITE_COMMAND,
            NO_REASON,
            TWO_VALUES,
            medial_n,
            lateral_n,
            0.0,
            0.0,
            0.0,
        )
        return False
    return True


@kernel_function
def check_measurement(settings, state, r, dt_s, how, sequence, time_s, flexion, ap, ie, missing):
    """``SafetySupervisor._check_measurement``: freshness, the watchdog and the held reading.

    ``sequence`` is NaN when absent; ``missing`` says a channel is absent (its value NaN).
    """
    if how == NON_FINITE:
        latch(
            state,
            r,
            dt_s,
            NON_FINITE_MEASUREMENT,
            BAD_VALUES,
            FIVE_VALUES,
            sequence,
            time_s,
            flexion,
            ap,
            ie,
        )
        return False
    if how == NON_INTEGER_SEQUENCE:
        latch(
            state, r, dt_s, NON_FINITE_MEASUREMENT, BAD_SEQUENCE, NO_VALUES, 0.0, 0.0, 0.0, 0.0, 0.0
        )
        return False
    fresh = False
    kind = WATCHDOG_MISSING
    why = WHY_NO_MEASUREMENT
    if how == NOT_A_MEASUREMENT:
        why = WHY_NOT_A_MEASUREMENT
    elif how == PRESENT:
        has_sequence = not math.isnan(sequence)
        last_sequence = state.last_sequence[r]
        same_sequence = has_sequence and not math.isnan(last_sequence)
        same_sequence = same_sequence and sequence <= last_sequence
        last = state.last_values[r]
        same_values = settings.watchdog_identical_values[r] and state.has_last_values[r]
        same_values = same_values and flexion == last[0] and ap == last[1] and ie == last[2]
        if has_sequence:
            state.last_sequence[r] = (
                sequence if math.isnan(last_sequence) else py_max(last_sequence, sequence)
            )
        last[0] = flexion
        last[1] = ap
        last[2] = ie
        state.has_last_values[r] = True
        if missing:
            why = WHY_CHANNEL_MISSING
        elif same_sequence or same_values:
            kind = WATCHDOG_FROZEN
            why = WHY_REPEATS
        else:
            fresh = True
    if fresh:
        state.stale_samples[r] = 0
        held = state.held[r]
        held[0] = sequence
        held[1] = time_s
        held[2] = flexion
        held[3] = ap
        held[4] = ie
        state.has_held[r] = True
        set_active(state, r, dt_s, SENSOR_STALE, FALSE, NO_REASON, NO_VALUES, 0.0, 0.0, 0.0)
        return True
    if state.stale_samples[r] == 0 or kind == WATCHDOG_FROZEN:
        state.stale_kind[r] = kind
    stale = state.stale_samples[r] + 1
    state.stale_samples[r] = stale
    set_active(state, r, dt_s, SENSOR_STALE, TRUE, why, ONE_VALUE, float(stale), 0.0, 0.0)
    watchdog = settings.watchdog_samples[r]
    if stale >= watchdog and state.fault_kind[r] == NO_FAULT:
        latch(
            state,
            r,
            dt_s,
            state.stale_kind[r],
            why,
            ONE_VALUE,
            float(stale),
            float(watchdog),
            0.0,
            0.0,
            0.0,
        )
    return False


# -- soft limits (thesis Sec. 2.4.2) -----------------------------------------------------------


@kernel_function
def soft_limit_at(settings, r, column, flexion_deg):
    """A soft-limit column linearly interpolated in flexion, held beyond the table ends."""
    xs = settings.soft_flexion_deg[r]
    n = settings.soft_n_points[r]
    if flexion_deg <= xs[0]:
        return column[0]
    if flexion_deg >= xs[n - 1]:
        return column[n - 1]
    i = bisect_right(xs, n, flexion_deg)
    t = (flexion_deg - xs[i - 1]) / (xs[i] - xs[i - 1])
    return column[i - 1] + t * (column[i] - column[i - 1])


@kernel_function
def restraint_force_n(excess, gain_n, length, cap_n):
    """``min(cap, G (exp(d / L) - 1 - d / L))`` for ``d > 0``, else 0 (C1 at the limit)."""
    if not excess > 0.0:
        return 0.0
    z = excess / length
    if z > 50.0:  # exp would only overflow towards the cap anyway
        return cap_n
    return py_min(cap_n, gain_n * (math.expm1(z) - z))


@kernel_function
def restraint(settings, state, r, dt_s, dof, cap_n):
    """Lagged restraint of ``dof`` from the last fresh reading (``SafetySupervisor._restraint``)."""
    kind = SOFT_LIMIT_AP + dof
    on = settings.soft_on[r] and state.has_held[r]
    on = on and (settings.soft_ap_on[r] if dof == AP else settings.soft_ie_on[r])
    if not on:
        state.restraint_n[r, dof] = 0.0
        set_active(state, r, dt_s, kind, FALSE, NO_REASON, NO_VALUES, 0.0, 0.0, 0.0)
        return 0.0
    held = state.held[r]
    if dof == AP:
        limit = soft_limit_at(settings, r, settings.soft_max_ap_mm[r], held[2])
        excess = held[3] - limit
        gain = settings.soft_ap_gain_n[r]
        length = settings.soft_ap_length_mm[r]
    else:
        limit = soft_limit_at(settings, r, settings.soft_max_ie_deg[r], held[2])
        excess = held[4] - limit
        gain = settings.soft_ie_gain_n[r]
        length = settings.soft_ie_length_deg[r]
    raw = restraint_force_n(excess, gain, length, cap_n)
    tau = settings.soft_time_constant_s[r]
    lagged = (tau * state.restraint_n[r, dof] + dt_s * raw) / (tau + dt_s)
    if raw == 0.0 and lagged < 1e-6:  # snap a decayed lag to zero so the event can end
        lagged = 0.0
    state.restraint_n[r, dof] = lagged
    set_active(state, r, dt_s, kind, lagged > 0.0, NO_REASON, TWO_VALUES, excess, lagged, limit)
    return lagged


@kernel_function
def targets(settings, state, r, dt_s, medial_n, lateral_n):
    """Commands plus restraint, clipped to ``[0, f_max]`` (Sec. 2.4.2, Eq. 4.4-4.5): an AP
    restraint pulls both PAMs equally, an IE restraint is an external IE component."""
    cap = settings.f_max_n[r]
    inside = 0.0 <= medial_n <= cap and 0.0 <= lateral_n <= cap
    set_active(
        state, r, dt_s, COMMAND_CLIPPED, not inside, NO_REASON, TWO_VALUES, medial_n, lateral_n, cap
    )
    r_ap = restraint(settings, state, r, dt_s, AP, cap)
    r_ie = restraint(settings, state, r, dt_s, IE, 2.0 * cap)
    m = py_max(medial_n, 0.0) + r_ap - 0.5 * r_ie
    lat = py_max(lateral_n, 0.0) + r_ap + 0.5 * r_ie
    return py_min(py_max(m, 0.0), cap), py_min(py_max(lat, 0.0), cap)


# -- one sample --------------------------------------------------------------------------------


@kernel_function
def supervise(
    settings,
    state,
    r,
    dt_s,
    medial_n,
    lateral_n,
    real,
    how,
    sequence,
    time_s,
    flexion,
    ap,
    ie,
    missing,
):
    """One supervised sample of run ``r``: the PAM force commands ``(medial_n, lateral_n)``."""
    commands_ok = check_commands(state, r, dt_s, medial_n, lateral_n, real)
    measurement_ok = check_measurement(
        settings, state, r, dt_s, how, sequence, time_s, flexion, ap, ie, missing
    )
    state.inputs_valid[r] = commands_ok and measurement_ok and state.stale_samples[r] == 0
    f_max = settings.f_max_n[r]
    fall = settings.fall_rate_n_per_s[r] * dt_s
    prev_m = state.output_n[r, 0]
    prev_l = state.output_n[r, 1]
    upper_m = py_max(f_max, prev_m - fall)  # a lowered f_max is reached at the fall rate
    upper_l = py_max(f_max, prev_l - fall)
    ramping = py_max(prev_m, prev_l) > f_max
    set_active(state, r, dt_s, F_MAX_RAMP, ramping, NO_REASON, TWO_VALUES, prev_m, prev_l, f_max)
    if state.fault_kind[r] != NO_FAULT:
        ramp = settings.fault_ramp_rate_n_per_s[r] * dt_s
        out_m = py_max(0.0, prev_m - ramp)
        out_l = py_max(0.0, prev_l - ramp)
    else:
        target_m, target_l = targets(settings, state, r, dt_s, medial_n, lateral_n)
        rise = settings.rise_rate_n_per_s[r] * dt_s
        out_m = prev_m + py_min(rise, py_max(-fall, target_m - prev_m))
        out_l = prev_l + py_min(rise, py_max(-fall, target_l - prev_l))
        limited = out_m != target_m or out_l != target_l
        set_active(
            state, r, dt_s, SLEW_LIMITED, limited, NO_REASON, TWO_VALUES, target_m, target_l, 0.0
        )
    out_m = py_min(py_max(out_m, 0.0), upper_m)
    out_l = py_min(py_max(out_l, 0.0), upper_l)
    state.output_n[r, 0] = out_m
    state.output_n[r, 1] = out_l
    for kind in range(N_FAULTS):
        state.faults_previous[r, kind] = state.faults_now[r, kind]
        state.faults_now[r, kind] = False
    state.sample_index[r] += 1
    return out_m, out_l


@kernel_function
def reset_fault(state, r, dt_s):
    """The clinician's reset (``SafetySupervisor.reset``): clears the latched fault only if the
    last sample's inputs were valid; logs ``reset`` or ``reset_refused``."""
    kind = state.fault_kind[r]
    if kind == NO_FAULT:
        return True
    if not state.inputs_valid[r]:
        stale = state.stale_samples[r]
        log_event(
            state,
            r,
            dt_s,
            RESET_REFUSED,
            NO_REASON,
            ONE_VALUE,
            float(stale),
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )
        return False
    log_event(state, r, dt_s, RESET, NO_REASON, NO_VALUES, float(kind), 0.0, 0.0, 0.0, 0.0, 0.0)
    state.fault_kind[r] = NO_FAULT
    return True
