"""Logs: ``kill -9`` of a ``fit`` process keeps the logged scalars; truncated, empty
and foreign log files are read or named, never a crash."""

from __future__ import annotations

import contextlib
import io
import random
import time

from faultlib import start_cli

from barrierflow.cli.logs import collect_series
from barrierflow.cli.main import main
from barrierflow.training.mcap_logger import MCAPLogger, read_log


def _logs(path) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(["logs", str(path)])
    return rc, err.getvalue()


def test_kill_9_of_fit_keeps_the_log_and_resume_continues(faults, tiny_recipe, tmp_path):
    """Bug caught: ``kill -9`` of fit left a 0-byte log.mcap and ``logs`` crashed on the run
    and on its resumed continuation (defect 6)."""
    run = tmp_path / "run"
    def reached_step_10() -> bool:  # only the newest 2 checkpoints are kept: step 10 may already be pruned
        return any(int(p.name[5:]) >= 10 for p in (run / "checkpoints").glob("step_*") if p.name[5:].isdigit())

    proc = start_cli(["fit", str(tiny_recipe), "--out", str(run), "--set", "train.steps=100000",
                      "--set", "train.checkpoint_every=5"])
    try:
        deadline = time.monotonic() + 240
        while not reached_step_10() and proc.is_alive():
            assert time.monotonic() < deadline, "fit did not reach step 10"
            time.sleep(0.02)
        time.sleep(random.Random(7).uniform(0.0, 0.3))
        proc.kill()  # SIGKILL: no handler, no finally
        proc.join()
    finally:
        if proc.is_alive():
            proc.kill()
    assert reached_step_10(), f"child exit code {proc.exitcode}"
    newest = max(int(p.name[5:]) for p in (run / "checkpoints").glob("step_*"))
    messages, complete = read_log(run / "log.mcap")
    steps = {m["step"] for topic, _, m in messages if topic == "/train"}
    missing = sorted(set(range(1, newest + 1)) - steps)
    faults.record("kill -9 of fit: every scalar up to the newest checkpoint is in log.mcap", not missing and
                  not complete, lost_data=bool(missing), detail=f"newest checkpoint {newest}, missing {missing[:5]}")
    rc, err = _logs(run)
    faults.record("`logs` on the killed run", rc == 0 and "cut short" in err, detail=err[-300:])

    total = max(steps) + 2  # the killed run logged past its newest checkpoint: redo those steps and more
    with contextlib.redirect_stdout(io.StringIO()):
        rc = main(["fit", str(tiny_recipe), "--out", str(run), "--resume", "--set", f"train.steps={total}"])
    series, _ = collect_series(run)
    points = dict(series["/train"]["loss"])
    resumed = {m["step"]: m["loss"] for t, _, m in read_log(run / f"log.resume-step_{newest:06d}.mcap")[0]
               if t == "/train"}
    faults.record("--resume after kill -9 continues from the newest checkpoint; logs join both segments",
                  rc == 0 and sorted(points) == list(range(1, total + 1)) and sorted(resumed) == list(
                      range(newest + 1, total + 1)) and all(points[k] == v for k, v in resumed.items()),
                  detail=f"newest {newest}, resumed steps {sorted(resumed)[:3]}..")
    rc, err = _logs(run)
    faults.record("`logs` on the resumed run", rc == 0, detail=err[-300:])


def _full_log(path, n=60):
    with MCAPLogger(path, flush_every_s=0.0) as log:
        log.log_config({"name": "x"})
        for i in range(1, n + 1):
            log.log_scalars("train", i, {"loss": 1.0 / i})
    return read_log(path)[0]


def test_truncated_logs_read_a_prefix(faults, tmp_path):
    """Bug caught: a truncated log.mcap crashed ``logs``. Every cut must read a prefix of the
    messages (the truth: the complete file's messages)."""
    full = tmp_path / "full.mcap"
    truth = _full_log(full)
    data = full.read_bytes()
    rng = random.Random(3)
    cuts = sorted({rng.randrange(9, len(data)) for _ in range(25)})
    bad = []
    for cut in cuts:
        f = tmp_path / "cut.mcap"
        f.write_bytes(data[:cut])
        got, complete = read_log(f)
        if got != truth[: len(got)] or complete:
            bad.append(cut)
    faults.record(f"{len(cuts)} random truncations read a prefix", not bad, lost_data=bool(bad), detail=str(bad))
    crashes = []
    for seed in range(60):  # damaged length fields once crashed with OverflowError / MemoryError (seeds 11, 50)
        flipped = bytearray(data)
        for i in random.Random(seed).sample(range(40, len(data)), 20):
            flipped[i] ^= 0xFF
        (tmp_path / "flip.mcap").write_bytes(bytes(flipped))
        try:
            read_log(tmp_path / "flip.mcap")
        except Exception as err:  # a crash is what this case catches
            crashes.append(f"seed {seed}: {err!r}"[:120])
    faults.record("bit flips inside a log: read without a crash", not crashes, detail="; ".join(crashes[:3]))


def test_logs_names_empty_and_foreign_files(faults, tmp_path):
    """Bug caught: an empty or non-MCAP log*.mcap crashed ``logs`` (a run killed before its
    first flush left exactly that)."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "log.mcap").write_bytes(b"")
    faults.cli_error("`logs` on a run whose only log is empty", ["logs", str(run)], "log.mcap", "empty")
    _full_log(run / "log.resume-step_000004.mcap", n=8)
    rc, err = _logs(run)
    faults.record("`logs` skips an empty log and reads the others", rc == 0 and "log.mcap" in err, detail=err[-300:])
    (tmp_path / "junk.mcap").write_bytes(b"not a log at all" * 10)
    faults.cli_error("`logs` on a foreign file", ["logs", str(tmp_path / "junk.mcap")], "junk.mcap", "not an MCAP")
    faults.cli_error("`logs` on a missing path", ["logs", str(tmp_path / "nope")], "nope")
    below_a_file = str(tmp_path / "junk.mcap" / "plots")
    faults.cli_error("`logs` with --plots below a file", ["logs", str(run), "--plots", below_a_file], "--plots")


def test_resumed_segments_sort_by_start_step(faults, tmp_path):
    """Bug caught: ``log.resume-step_000004-2.mcap`` (a second resume from the same checkpoint)
    sorted before ``log.resume-step_000004.mcap``, so the older values won."""
    run = tmp_path / "run"
    segments = [("log.mcap", 3.0), ("log.resume-step_000004.mcap", 2.0), ("log.resume-step_000004-2.mcap", 1.0)]
    for name, value in segments:
        with MCAPLogger(run / name) as log:
            log.log_scalars("train", 5, {"loss": value})
    series, _ = collect_series(run)
    faults.record("the newest segment's value wins", series["/train"]["loss"] == [(5, 1.0)],
                  detail=str(series["/train"]["loss"]))
