"""The evaluation's precision/recall picture, drawn from the committed results."""

from __future__ import annotations

import json
from pathlib import Path

from mocaprec.cli.plots import plot_precision_recall, plot_query_times

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "eval_retrieval.json"


def test_precision_recall_plot_of_the_committed_evaluation(tmp_path):
    report = json.loads(RESULTS.read_text())
    png = plot_precision_recall(report, tmp_path / "pr.png")
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 30_000
    # one direction alone is drawn too (a run of the evaluation that stopped early)
    one = plot_precision_recall({"A->B": report["A->B"]}, tmp_path / "one.png")
    assert 10_000 < one.stat().st_size < len(data)


def test_query_time_plot_of_the_committed_evaluation(tmp_path):
    png = plot_query_times(json.loads(RESULTS.read_text()), tmp_path / "t2.png")
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_a_picture_that_cannot_be_written_is_one_clear_error(tmp_path):
    import matplotlib.pyplot as plt
    import pytest

    from mocaprec.engine.errors import MocapError

    before = len(plt.get_fignums())
    with pytest.raises(MocapError, match=r"no-folder/t2\.png: cannot write the picture"):
        plot_query_times(json.loads(RESULTS.read_text()), tmp_path / "no-folder" / "t2.png")
    assert len(plt.get_fignums()) == before  # the figure was closed all the same
