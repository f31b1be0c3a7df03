"""The [ros2] settings from TOML."""

from __future__ import annotations

from pathlib import Path

import pytest

from segmentation.core.errors import ConfigError
from service.ros2 import KeyStyle, cdr, load_ros2_settings


def test_settings_from_toml(tmp_path: Path) -> None:
    path = tmp_path / "ros2.toml"
    path.write_text('[ros2]\nstyle = "bridge"\nnamespace = "bot1"\nslop_s = 0.01\n'
                    'detections_2d_topic = ""\ninfo_sync = "latest"\n\n[service]\nworkers = 1\n')
    s = load_ros2_settings(path)
    assert s.style is KeyStyle.BRIDGE and s.slop_ns == 10_000_000 and s.info_sync == "latest"
    assert s.source == "bot1/camera/color/image_raw" and not s.detections_2d_topic
    assert load_ros2_settings(None, {"distro": "humble"}).distro is cdr.Distro.HUMBLE
    for bad in ({"style": "dds"}, {"domain_id": 300}, {"color_topic": "/a/*"}, {"slop_s": -1.0},
                {"detections_3d_topic": "", "detections_2d_topic": ""}, {"colour_topic": "/x"}):
        with pytest.raises(ConfigError):
            load_ros2_settings(None, bad)
