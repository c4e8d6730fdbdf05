import numpy as np

from teleop_app.glove.base import GloveSource
from teleop_app.glove.frame import GloveFrame
from teleop_app.glove.live import LiveSource, LiveSourceConfig


def _frame(seq: int, source: str = "glove") -> GloveFrame:
    return GloveFrame(seq * 0.01, seq, source, np.zeros((21, 3)), np.zeros(3), [1, 0, 0, 0])


def test_serves_each_fresh_frame_once():
    src = LiveSource(LiveSourceConfig(stale_after_s=0.1), clock=lambda: 0.0)
    assert isinstance(src, GloveSource) and src.next_frame(0.0) is None
    src.push(_frame(1), recv_s=1.0)
    src.push(_frame(2), recv_s=1.01)
    assert src.next_frame(1.02).seq == 2  # newest wins, no backlog
    assert src.next_frame(1.03) is None
    assert src.counters.received == 2 and src.counters.served == 1


def test_stale_frames_are_not_served():
    src = LiveSource(LiveSourceConfig(stale_after_s=0.1))
    src.push(_frame(1), recv_s=1.0)
    assert src.is_stale(1.2) and src.next_frame(1.2) is None and src.counters.stale == 1


def test_out_of_order_and_malformed_are_counted_not_raised():
    src = LiveSource()
    assert src.push(_frame(5), recv_s=0.0)
    assert not src.push(_frame(4), recv_s=0.0) and src.counters.out_of_order == 1
    assert src.push(_frame(1, "other"), recv_s=0.0)  # seq is per source
    assert src.push(_frame(0), recv_s=0.0) is False
    assert not src.push_message({"schema": "glove_frame", "v": 1, "keypoints": [1, 2]})
    assert src.push_message(_frame(9).to_message(), recv_s=0.0)
    assert src.counters.malformed == 1 and src.next_frame(0.0).seq == 9


def test_restarted_publisher_is_accepted():
    src = LiveSource()
    src.push(_frame(5000), recv_s=0.0)
    assert src.push(_frame(0), recv_s=0.0)
