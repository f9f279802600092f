"""bench reports each stage it begins (the command's progress bar follows them)."""

import tempfile

from fpev_can.bench import BenchOptions, run_all
from fpev_can.bench.runner import stages
from fpev_can.nodes.setup import load_setup


def test_run_all_announces_every_stage_in_order(sawyer_cfg, tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the stream cache goes here
    opts = BenchOptions.make(1, True, skip_loop=True)
    seen: list[str] = []
    run_all(load_setup(sawyer_cfg), opts, progress=seen.append)
    assert seen == stages(opts) == ["input stream", "codec", "cycle", "replay"]
    assert stages(BenchOptions.make(1, True))[-3:] == [
        "closed loop",
        "closed loop baseline",
        "closed loop, two processes",
    ]
