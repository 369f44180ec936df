"""Progress of the command line's long jobs (sweeps, reproduction, tuning), on stderr.

`Progress` is what the commands hand to the library as its `progress` argument (the library
calls it with one event dict per finished chunk of a sweep or step of a tuning run) and what
they write their own messages to (`line`). On a terminal the events drive a tqdm bar per job
(done / total, rate, ETA) and messages are written above the bars; when stderr is not a
terminal (a log file, CI) each event is one plain line; with ``--quiet`` nothing is written.
stdout stays the command's result.
"""

import sys

from btslip_jax.simulation.progress import format_progress


def _counts(ev):
    """(label, done, total, unit) of a library progress event: a sweep's (cells) or another
    job's (done, total, unit)."""
    if "cells_done" in ev:
        return ev["label"], ev["cells_done"], ev["cells_total"], "cells"
    return ev["label"], ev["done"], ev["total"], ev.get("unit", "it")


class Progress:
    """Progress reporter: `quiet` writes nothing; `bar` (default: stderr is a terminal) draws
    tqdm bars, otherwise plain lines. Call it with library events; `line(msg)` for messages."""

    def __init__(self, quiet=False, bar=None, stream=None):
        self.quiet = quiet
        self.stream = sys.stderr if stream is None else stream
        self.bar = (not quiet and self.stream.isatty()) if bar is None else bar
        self._bars = {}

    def line(self, message):
        """One message line (above the bars on a terminal)."""
        if self.quiet:
            return
        if self.bar:
            from tqdm import tqdm

            tqdm.write(message, file=self.stream)
        else:
            print(message, file=self.stream, flush=True)

    def __call__(self, ev):
        """One library progress event (see `simulation.sweep` and `tune`)."""
        if self.quiet:
            return
        if not self.bar:
            print(format_progress(ev), file=self.stream, flush=True)
            return
        from tqdm import tqdm

        label, done, total, unit = _counts(ev)
        bar = self._bars.get(label)
        if bar is None or bar.total != total or done < bar.n:
            if bar is not None:
                bar.close()
            bar = self._bars[label] = tqdm(total=total, desc=label, unit=unit,
                                           file=self.stream, dynamic_ncols=True)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()
            del self._bars[label]

    def close(self):
        """Close the bars still open (a job that stopped early)."""
        for bar in self._bars.values():
            bar.close()
        self._bars.clear()
