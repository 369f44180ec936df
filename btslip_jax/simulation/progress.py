"""Progress events of long library jobs (sweeps, tuning runs).

A job with a ``progress`` argument calls `emit(progress, ev)` once per unit of work with an
event dict: ``label``, and either a sweep's ``cells_done``, ``cells_total``, ``cells_per_s``,
``eta_s`` ... (`simulation.sweep`) or another job's ``done``, ``total``, ``unit`` and a
readable ``line``. ``progress=True`` prints `format_progress(ev)` to stderr, False is silent,
a callable receives the event in every process (the command line's `app.progress.Progress`
draws bars with it).
"""

import math
import sys

import jax


def format_seconds(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m:d}:{sec:02d}"


def format_progress(ev: dict) -> str:
    """One progress line from a progress event dict."""
    if "cells_done" not in ev:
        return ev["line"]
    return (
        f"[{ev['label']}] chunk {ev['chunk'] + 1}/{ev['chunks']}: "
        f"{ev['cells_done']}/{ev['cells_total']} cells "
        f"({100.0 * ev['cells_done'] / max(ev['cells_total'], 1):.1f}%), "
        f"{ev['cells_per_s']:.3g} cells/s, ETA {format_seconds(ev['eta_s'])}, "
        f"resumed {ev['resumed_chunks']} chunks"
    )


def emit(progress, ev: dict) -> None:
    """Report one event: to the callable, as a line on stderr (True; only process 0 of a
    multi-process run prints), or not at all."""
    if callable(progress):
        progress(ev)
    elif progress and jax.process_index() == 0:
        print(format_progress(ev), file=sys.stderr, flush=True)
