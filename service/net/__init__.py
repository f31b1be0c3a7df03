"""The network room: everything that speaks Zenoh, and the formats it speaks.

- :mod:`service.net.node` — the service: frames in, detections out, status, liveliness;
- :mod:`service.net.client` — the client side (publish frames, receive detections, status);
- :mod:`service.net.publisher` — a camera's frames through Zenoh shared memory;
- :mod:`service.net.config` — the service's settings tree and the Zenoh session;
- :mod:`service.net.wire`, :mod:`service.net.wireheader`, :mod:`service.net.imageheaders` —
  the frame message (docs/protocol.md);
- :mod:`service.net.messages` — the JSON detections and error messages;
- :mod:`service.net.ros2_bridge` — ROS 2 camera topics in, vision_msgs out.

Zenoh is imported here and nowhere else (tests/test_boundaries.py checks it).
"""
