"""The live web viewer's record follower (common/outputs/web_viewer.py), on a real Rerun child."""

from __future__ import annotations

import pytest

from atm4d.common.outputs.records import AirspaceRecord, DecisionRecord, RecordWriter
from atm4d.common.outputs.web_viewer import RecordsTail, WebViewer, open_viewer

pytestmark = pytest.mark.slow


def test_records_tail_logs_each_new_record_once(tmp_path):
    with WebViewer() as viewer:
        tail = RecordsTail(tmp_path, viewer, every_s=60.0)  # polled by hand below
        w = RecordWriter(tmp_path / "nm.jsonl")
        w.write(AirspaceRecord(edge_m=40.0))
        w.write(DecisionRecord(wall_time_s=1.0, text="alpha admitted", level="INFO"))
        w.close()
        assert tail.poll() == 2
        assert tail.poll() == 0  # nothing new
        w = RecordWriter(tmp_path / "agent_alpha.jsonl")
        w.write(DecisionRecord(wall_time_s=2.0, text="flying", level="INFO"))
        w.close()
        assert tail.poll() == 1
        tail.close()


def test_no_viewer_unless_asked():
    assert open_viewer(None) is None
