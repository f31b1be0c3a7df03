"""The service: the pipeline that runs the stages, tracking, sinks, recordings, the CLI, and
the network room.

What it holds:

- :mod:`service.net` — everything that speaks Zenoh (node, client, publisher, config, the
  wire format, messages, the ROS 2 bridge); Zenoh is imported nowhere else;
- :mod:`~service.pipeline` (segment, measure, classify, track per frame) and
  :mod:`~service.detections` (``Detections``, the column data model);
- :mod:`service.tracking` (ids, static/dynamic, speed), :mod:`service.sinks` (workbook, CSV,
  JSONL, the crash-safe journal);
- frames from files: :mod:`~service.recording_sources` (any recording as a frame source),
  :mod:`service.ros` (ROS 1/2 bags), :mod:`service.ros2` (ROS 2 messages and keys);
- the service's Zenoh-free machinery: :mod:`~service.scheduler`, :mod:`~service.pending`,
  :mod:`~service.sources`, :mod:`~service.stats`, :mod:`~service.allocator`,
  :mod:`~service.watch`;
- :mod:`service.cli` — the ``rgbd-detect`` command.
"""
