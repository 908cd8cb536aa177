"""MCAP logs open with the mcap reader (JSON-schema channels); `logs` writes plots."""

from __future__ import annotations

import json

import torch
from mcap.reader import make_reader
from tiny import DictData, Regressor

from barrierflow.flow import SampleTrace
from barrierflow.training import Trainer
from barrierflow.training.mcap_logger import MCAPLogger


def test_mcap_channels_are_json_schema(tmp_path):
    path = tmp_path / "log.mcap"
    with MCAPLogger(path) as log:
        log.log_config({"train": {"steps": 3}})
        torch.manual_seed(0)
        Trainer(max_steps=6, batch_size=8, logger=log, log_every=2).fit(Regressor(), DictData())
        trace = SampleTrace()
        for k in range(3):
            trace.begin_step(k, k / 3)
            trace.log("h", torch.tensor([0.1 * k, 0.2]))
        log.log_trace(6, trace)
        log.log_rollout(0, torch.zeros(4, 2), ["j1", "j2"], fps=10)
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert {"/config", "/events", "/train", "/sampler/trace", "/rollout/joints"} <= topics
        assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
        assert all(c.message_encoding == "json" for c in summary.channels.values())
        train = [json.loads(m.data) for _, c, m in reader.iter_messages(topics=["/train"])]
    assert [m["step"] for m in train] == [2, 4, 6]
    assert all(m["loss"] > 0 and "steps_per_s" in m for m in train)


def test_progress_bar_prints_rate_and_eta(capsys):
    import io

    from barrierflow.training import ProgressBar

    stream = io.StringIO()
    Trainer(max_steps=4, batch_size=8, callbacks=[ProgressBar(stream=stream)]).fit(
        Regressor(), DictData()
    )
    text = stream.getvalue()
    assert "step 4/4" in text and "steps/s" in text and "ETA" in text and "loss" in text
