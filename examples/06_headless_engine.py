"""Run the dashboard's live engine without a browser: step it, change a setting, read it.

``kneebrace.LiveRun`` is the engine behind each dashboard tab: the same closed loop as a batch
run (``kneebrace.loop.build_closed_loop``), stepped in chunks as the dashboard does (about 33
samples per 30 Hz frame at 1 kHz), with a bounded history, a per-stride recovery (Eq. 5.1) and
a log of every settings change with its time and stride. Useful to script what a clinician
would do with the sliders and check the outcome.

    python examples/06_headless_engine.py [--fast] [--out DIR]
"""

from __future__ import annotations

from _common import parse_args

import kneebrace as kb
from kneebrace.plots import plot_motion, save_figure

CHUNK = 33  # samples per dashboard frame


def main(argv: list[str] | None = None) -> kb.LiveRun:
    args = parse_args(__doc__.splitlines()[0], argv)
    run = kb.LiveRun(kb.Patient(code="EXAMPLE-6"), kb.BraceSettings(priority_r=1.0))
    seconds = 4.0 if args.fast else 20.0
    frames = int(seconds * run.sample_rate_hz / CHUNK)
    for frame in range(frames):
        if frame == frames // 2:  # half-way, the "clinician" moves the priority slider
            run.apply_settings(run.settings.replace(priority_r=0.5))
        run.step(CHUNK)
    print(f"ran {run.time_s:.1f} s; settings now {run.settings.priority_r=}")
    for change in run.changes:
        print(
            f"  at {change.time_s:.2f} s (stride {change.cycle}): "
            f"{change.what} {change.old} -> {change.new}"
        )
    for cycle in run.completed_cycles():
        ap = "n/a" if cycle.recovery_ap_pct is None else f"{cycle.recovery_ap_pct:.1f} %"
        ie = "n/a" if cycle.recovery_ie_pct is None else f"{cycle.recovery_ie_pct:.1f} %"
        print(f"  stride {cycle.cycle:2d}: AP {ap}, IE {ie}")
    history = run.history(last_samples=int(4 * run.sample_rate_hz))
    save_figure(plot_motion(history, title="Live run, last 4 s"), args.out / "06_live_motion.png")
    return run


if __name__ == "__main__":
    main()
