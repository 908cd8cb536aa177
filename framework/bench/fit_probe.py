"""``python -m barrierflow.bench.fit_probe fit RECIPE ...``: ``barrierflow fit`` in this process,
watched for ``bench train --frames``: resident memory of the process and its DataLoader workers
(sampled from /proc) and the wall-clock (epoch) time of every optimizer step (the rate over all steps and over
the second half). Prints one line
``FIT_PROBE {json}`` on stderr at the end."""

from __future__ import annotations

import json
import os
import resource
import sys
import threading
import time
from pathlib import Path

#: seconds between memory samples
INTERVAL = 0.25


class MemoryWatch:
    """Peak of the summed RSS and PSS of this process and its descendants (PSS counts a page
    shared by forked workers once), sampled every ``interval`` seconds in a thread."""

    def __init__(self, interval: float = INTERVAL) -> None:
        self.interval, self.peak_rss, self.peak_pss = interval, 0, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> MemoryWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.sample()

    def sample(self) -> None:
        """Add one sample of the process tree."""
        rss = pss = 0
        for pid in _tree(os.getpid()):
            try:
                rollup = Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()[1:]  # line 0: the range
                fields = dict(line.split(":", 1) for line in rollup)
            except (FileNotFoundError, ProcessLookupError, PermissionError):
                continue  # a worker that just exited
            rss += int(fields["Rss"].split()[0]) * 1024
            pss += int(fields["Pss"].split()[0]) * 1024
        self.peak_rss, self.peak_pss = max(self.peak_rss, rss), max(self.peak_pss, pss)

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            self.sample()


def _tree(root: int) -> list[int]:
    """``root`` and every process below it, from the parent ids in /proc/*/stat."""
    parent: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            parent[int(stat.parent.name)] = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (FileNotFoundError, ProcessLookupError, IndexError, ValueError):
            continue
    tree, frontier = [root], [root]
    while frontier:
        frontier = [pid for pid, ppid in parent.items() if ppid in frontier]
        tree += frontier
    return tree


def main(argv: list[str]) -> int:
    """Run the ``barrierflow`` command line ``argv`` with the probes; report on stderr."""
    from barrierflow.cli.main import main as cli
    from barrierflow.training import trainer

    steps: list[float] = []
    train_step = trainer.Trainer._train_step

    def timed(self: trainer.Trainer, *args: object, **kwargs: object) -> dict[str, float]:
        out = train_step(self, *args, **kwargs)
        steps.append(time.time())
        return out

    trainer.Trainer._train_step = timed  # type: ignore[method-assign]
    with MemoryWatch() as watch:
        rc = cli(argv)
    report = {
        "rc": rc,
        "steps": len(steps),
        "first_step_time": steps[0] if steps else None,
        "steps_per_s": (len(steps) - 1) / (steps[-1] - steps[0]) if len(steps) > 1 else None,
        # the second half alone: the steady rate once caches filled during the first epochs
        "late_steps_per_s": (len(steps) - 1 - len(steps) // 2) / (steps[-1] - steps[len(steps) // 2])
        if len(steps) > 3 else None,
        "peak_rss_mib": max(watch.peak_rss / 2**20, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
        "peak_pss_mib": watch.peak_pss / 2**20,
    }
    print("FIT_PROBE " + json.dumps(report), file=sys.stderr)
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
