"""SceneConfig validation and loading."""

from __future__ import annotations

import pytest

from segmentation.core.errors import ConfigError, ValidationError
from segmentation.core.settings import from_mapping, to_mapping
from segmentation.synthetic import FruitTexture, PhotoSplit, SceneConfig, generate_scene


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"width": 0}, "width"),
        ({"height": 4.5}, "height"),
        ({"n_objects": (5, 2)}, "n_objects"),
        ({"n_objects": (1, 99)}, "n_objects"),
        ({"n_objects": (1.0, 3)}, "n_objects"),
        ({"fps": 0.0}, "fps"),
        ({"n_frames": 0}, "n_frames"),
        ({"moving_fraction": 1.5}, "moving_fraction"),
        ({"touching_fraction": -0.1}, "touching_fraction"),
        ({"photo_fraction": float("nan")}, "photo_fraction"),
        ({"slow_speed_range": (0.05, 0.02)}, "slow_speed_range"),
        ({"camera_tilt_deg_range": (30.0, 95.0)}, "camera_tilt_deg_range"),
        ({"camera_height_range": (0.5,)}, "camera_height_range"),
        ({"distance_range": (0.0, 1.0)}, "distance_range"),
        ({"max_range_m": 0.3}, "max_range_m"),
        ({"distance_range": (0.5, 5.0)}, "distance_range"),
        ({"photo_split": "test"}, "photo_split"),
        ({"fruit_texture": "paint"}, "fruit_texture"),
        ({"edge_band_px": (1, 50)}, "edge_band_px"),
        ({"shadows": 1}, "shadows"),
        ({"image_margin_px": -1}, "image_margin_px"),
        ({"depth_noise_at_1m": 0.5}, "depth_noise_at_1m"),
    ],
)
def test_bad_values_raise_naming_the_field(overrides: dict[str, object], field: str) -> None:
    with pytest.raises(ValidationError, match=f"^{field}: got .*; accepted: ") as info:
        SceneConfig(**overrides)  # type: ignore[arg-type]
    assert info.value.field == field


def test_defaults_and_enum_coercion() -> None:
    cfg = SceneConfig(photo_split="all", fruit_texture="tinted")  # type: ignore[arg-type]
    assert cfg.photo_split is PhotoSplit.ALL
    assert cfg.fruit_texture is FruitTexture.TINTED
    assert SceneConfig().n_objects == (1, 8)
    assert SceneConfig(width=1280).focal_px == pytest.approx(1050.0)


def test_from_mapping_round_trip() -> None:
    cfg = from_mapping(SceneConfig, {"n_objects": [2, 3], "fps": 30, "photo_split": "training"})
    assert cfg.n_objects == (2, 3)
    assert cfg.fps == 30.0
    assert cfg.photo_split is PhotoSplit.TRAINING
    assert from_mapping(SceneConfig, to_mapping(cfg)) == cfg
    with pytest.raises(ConfigError, match="bogus"):
        from_mapping(SceneConfig, {"bogus": 1})
    with pytest.raises(ConfigError, match="n_objects"):
        from_mapping(SceneConfig, {"n_objects": [3, 1]})


@pytest.mark.parametrize("seed", [-1, 1.5, True, "3"])
def test_bad_seed(seed: object) -> None:
    with pytest.raises(ValidationError, match="^seed: "):
        generate_scene(seed=seed)  # type: ignore[arg-type]


def test_bad_config_type() -> None:
    with pytest.raises(ValidationError, match="^config: "):
        generate_scene({"width": 640}, seed=0)  # type: ignore[arg-type]


def test_infeasible_layout_raises_config_error() -> None:
    cfg = SceneConfig(n_objects=(30, 32), box_size_range=(0.18, 0.2), photo_fraction=0.0,
                      can_fraction=0.0, width=64, height=48, image_margin_px=2)
    with pytest.raises(ConfigError, match="^n_objects: could not place 30"):
        generate_scene(cfg, seed=0)
