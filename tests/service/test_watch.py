"""The watch board: rate, latency and errors per source, then its objects."""

from __future__ import annotations

from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.pipeline import Pipeline, PipelineSettings
from service.watch import RATE_WINDOW_S, WatchBoard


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
