"""The watch board: rate, latency and errors per source, then its objects."""

from __future__ import annotations

from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.pipeline import Pipeline, PipelineSettings
from service.watch import MESSAGES_KEPT, RATE_WINDOW_S, WatchBoard


class Clock:
    t = 100.0

    def __call__(self) -> float:
        return self.t


def test_the_board_shows_rate_latency_errors_and_objects() -> None:
    f = generate_scene(SceneConfig(n_objects=(3, 3)), seed=7)[0]
    pipeline = Pipeline(PipelineSettings(classify=False))
    clock = Clock()
    board = WatchBoard(clock=clock)
    assert board.render() == "waiting for detections ..."
    for k in range(5):  # 10 frames/s, answered 5 ms after they arrived
        det = pipeline(Frame(f.color, f.depth, f.intrinsics, f.channel_order, k, k, "robot1/cam"))
        board.detections(det, {"received_ns": 1_000_000_000, "published_ns": 1_005_000_000})
        clock.t += 0.1
    board.error({"source": "robot2", "message": "magic: got b'xxxx'; accepted: b'RGBD'"})
    lines = board.render().splitlines()
    assert lines[0].startswith("robot1/cam  seq 4  10.0 frames/s  service 5.0 ms  last 0.1 s ago")
    assert lines[1].split() == ["id", "class", "score", "dist", "m", "state", "speed", "m/s"]
    rows = lines[2:2 + len(det)]
    assert [int(r.split()[0]) for r in rows] == det.track_ids.tolist() and len(det) == 3
    assert lines[-1] == ("robot2  seq -  0.0 frames/s  service nan ms  last 0.0 s ago  errors 1: "
                         "magic: got b'xxxx'; accepted: b'RGBD'")
    clock.t += RATE_WINDOW_S + 1  # old arrivals leave the window with the next message
    board.detections(det, {})
    assert " 0.0 frames/s" in board.render().splitlines()[0]


def test_a_piped_watch_gets_each_message_once() -> None:
    f = generate_scene(SceneConfig(n_objects=(2, 2)), seed=3)[0]
    pipeline = Pipeline(PipelineSettings(classify=False))
    board = WatchBoard(clock=Clock())
    assert board.new_messages() == ""
    dets = [pipeline(Frame(f.color, f.depth, f.intrinsics, f.channel_order, k, k, "cam"))
            for k in range(2)]
    for det in dets:
        board.detections(det, {"received_ns": 0, "published_ns": 2_000_000})
    board.error({"source": "cam2", "message": "bad frame"})
    lines = board.new_messages().splitlines()
    heads = [line for line in lines if not line.startswith(" ")]
    assert heads == ["cam  seq 0  service 2.0 ms  2 object(s)",
                     "cam  seq 1  service 2.0 ms  2 object(s)", "cam2  error: bad frame"]
    assert len(lines) == 3 + 2 * (1 + 2)  # column heads and 2 rows under each detections message
    assert board.new_messages() == ""  # printed once: nothing new, nothing printed
    board.detections(dets[1], {})
    assert board.new_messages().splitlines()[0] == "cam  seq 1  service 2.0 ms  2 object(s)"


def test_a_slow_reader_is_told_how_many_messages_it_missed() -> None:
    f = generate_scene(SceneConfig(n_objects=(1, 1)), seed=3)[0]
    det = Pipeline(PipelineSettings(classify=False))(f)
    board = WatchBoard(clock=Clock())
    for _ in range(MESSAGES_KEPT + 3):
        board.detections(det, {})
    lines = [line for line in board.new_messages().splitlines() if not line.startswith(" ")]
    assert lines[0] == "(3 older message(s) not shown: the output was read too slowly)"
    assert len(lines) == 1 + MESSAGES_KEPT
