"""The project's shared base, used by every package: the root error and its family
(:mod:`~segmentation.core.errors`), settings in TOML and atomic writes
(:mod:`~segmentation.core.settings`), read-only array views
(:mod:`~segmentation.core.arrays`) and time units (:mod:`~segmentation.core.units`).  It
imports nothing else of ours."""
