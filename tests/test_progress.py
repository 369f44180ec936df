"""Progress of long jobs: tqdm bars on a terminal, plain lines otherwise, nothing when quiet;
the library's jobs report through `simulation.progress.emit`."""

import io

import numpy as np

from btslip_jax.app.cli import build_parser
from btslip_jax.app.progress import Progress
from btslip_jax.simulation.progress import emit, format_progress
from btslip_jax.simulation.sweep import sweep


def sweep_events(n=40, chunk=10):
    events = []
    sweep(lambda x: 2 * x, np.arange(float(n)), chunk_size=chunk, progress=events.append,
          label="double")
    return events


def test_sweep_events_and_lines():
    events = sweep_events()
    assert [e["cells_done"] for e in events] == [10, 20, 30, 40]
    assert all(e["cells_total"] == 40 and e["label"] == "double" for e in events)
    assert format_progress(events[-1]).startswith("[double] chunk 4/4: 40/40 cells (100.0%)")
    tune_ev = {"label": "tune", "done": 1, "total": 3, "line": "tune [0/2] 0.5"}
    assert format_progress(tune_ev) == "tune [0/2] 0.5"


def test_plain_lines_when_not_a_terminal():
    out = io.StringIO()  # isatty() is False
    p = Progress(stream=out)
    assert not p.bar
    events = sweep_events()
    for ev in events:
        p(ev)
    p.line("a message")
    assert out.getvalue().splitlines() == [format_progress(e) for e in events] + ["a message"]


def test_bar_on_a_terminal():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    out = Terminal()
    p = Progress(stream=out)
    assert p.bar
    events = sweep_events()
    p(events[0])
    p(events[1])
    assert p._bars["double"].n == 20 and p._bars["double"].total == 40
    p(events[2])
    p(events[3])
    assert not p._bars  # a finished job's bar is closed, drawn at 40/40
    assert "double" in out.getvalue() and "40/40" in out.getvalue()
    p({"label": "tune", "done": 1, "total": 3, "unit": "steps", "line": "x"})
    assert p._bars["tune"].n == 1
    p.line("above the bar")
    p.close()
    assert not p._bars and "above the bar" in out.getvalue() and "1/3" in out.getvalue()


def test_quiet_writes_nothing():
    out = io.StringIO()
    p = Progress(quiet=True, stream=out)
    for ev in sweep_events():
        p(ev)
    p.line("hidden")
    emit(p, sweep_events()[0])
    assert out.getvalue() == ""


def test_emit_true_prints_to_stderr(capsys):
    emit(True, {"label": "t", "done": 1, "total": 2, "line": "one line"})
    emit(False, {"label": "t", "done": 2, "total": 2, "line": "silent"})
    assert capsys.readouterr().err == "one line\n"


def test_every_command_takes_quiet():
    parser = build_parser()
    assert parser.parse_args(["gait", "--quiet"]).quiet
    assert not parser.parse_args(["walk"]).quiet
    assert parser.parse_args(["reproduce", "--out", "x", "--quiet"]).quiet
