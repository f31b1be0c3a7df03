"""Zenoh I/O, the frame wire format, the pipeline, tracking, sinks and the CLI."""
