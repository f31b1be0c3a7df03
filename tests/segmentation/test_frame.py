from __future__ import annotations

import numpy as np
import pytest

from segmentation.core.errors import RgbdDetectError, ValidationError
from segmentation.frame import (
    ChannelOrder,
    DepthUnit,
    Frame,
    Intrinsics,
    depth_to_metres,
    radial_to_z,
    z_to_radial,
)

INTR = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)


def _frame(**kw: object) -> Frame:
    args: dict[str, object] = {
        "color": np.zeros((480, 640, 3), np.uint8),
        "depth": np.ones((480, 640), np.float32),
        "intrinsics": INTR,
    }
    args.update(kw)
    return Frame(**args)  # type: ignore[arg-type]


def test_frame_is_frozen_and_read_only() -> None:
    f = _frame()
    with pytest.raises(AttributeError):
        f.sequence = 3  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        f.depth[0, 0] = 2.0


def test_errors_share_one_root() -> None:
    with pytest.raises(RgbdDetectError):
        _frame(depth=np.ones((10, 10), np.float32))


@pytest.mark.parametrize(
    ("kw", "pattern"),
    [
        ({"color": np.zeros((480, 640), np.uint8)},
         r"color: got array of shape \(480, 640\).*\(H, W, 3\) uint8"),
        ({"color": np.zeros((480, 640, 3), np.float32)}, r"color: .*dtype float32"),
        ({"depth": np.ones((480, 641), np.float32)}, r"depth: got shape \(480, 641\).*\(480, 640\)"),
        ({"depth": np.ones((480, 640), np.uint16)}, r"depth: .*uint16.*float32 metres"),
        ({"depth": np.full((480, 640), -1.0, np.float32)}, r"depth: got 307200 negative or infinite"),
        ({"intrinsics": Intrinsics(525, 525, 320, 240, 320, 240)}, r"intrinsics: got size 320x240.*640x480"),
        ({"sequence": -1}, r"sequence: got -1; accepted: an integer >= 0"),
        ({"source": ""}, r"source: got ''"),
        ({"channel_order": "grb"}, r"channel_order: got 'grb'"),
        ({"pose": np.eye(3)}, r"pose: .*4x4"),
    ],
)
def test_frame_validation_names_field(kw: dict[str, object], pattern: str) -> None:
    with pytest.raises(ValidationError, match=pattern):
        _frame(**kw)


@pytest.mark.parametrize(
    ("kw", "pattern"),
    [
        ({"fx": 0.0}, r"intrinsics.fx: got 0.0; accepted: a finite number > 0"),
        ({"fy": float("nan")}, r"intrinsics.fy: got nan"),
        ({"cx": float("inf")}, r"intrinsics.cx: got inf"),
        ({"width": 0}, r"intrinsics.width: got 0"),
        ({"distortion": (0.1, 0.2, 0.3)}, r"intrinsics.distortion: got 3 coefficients"),
        # values a fuzzer sent (bench/fuzz.py): cx = 1e308 overflowed the plane fit
        ({"cx": 1e308}, r"intrinsics.cx: got 1e\+308; accepted: -640 to 1280 px"),
        ({"cy": -481.0}, r"intrinsics.cy: got -481.0; accepted: -480 to 960 px"),
        ({"fx": 640_001.0}, r"intrinsics.fx: got 640001.0; accepted: at most 1000 x the image's "
                            r"longer side \(640000 px\)"),
    ],
)
def test_intrinsics_validation(kw: dict[str, float], pattern: str) -> None:
    args: dict[str, object] = {"fx": 525.0, "fy": 525.0, "cx": 320.0, "cy": 240.0, "width": 640,
                               "height": 480}
    args.update(kw)
    with pytest.raises(ValidationError, match=pattern):
        Intrinsics(**args)  # type: ignore[arg-type]


def test_intrinsics_parse_and_round_trip() -> None:
    k = Intrinsics.parse("520.9, 521.0,325.1,249.7", width=640, height=480)
    assert (k.fx, k.fy, k.cx, k.cy) == (520.9, 521.0, 325.1, 249.7)
    assert Intrinsics.from_dict(k.to_dict()) == k
    assert Intrinsics.from_matrix(k.matrix, width=640, height=480) == k
    with pytest.raises(ValidationError, match="FX,FY,CX,CY"):
        Intrinsics.parse("1,2,3", width=640, height=480)


def test_deproject_project_round_trip() -> None:
    u = np.array([0.0, 319.5, 600.0])
    v = np.array([0.0, 239.5, 400.0])
    z = np.array([1.0, 2.0, 3.5])
    pts = INTR.deproject(u, v, z)
    assert pts[1, 0] == pytest.approx(0.0) and pts[1, 2] == 2.0
    np.testing.assert_allclose(INTR.project(pts), np.stack([u, v], 1), atol=1e-9)


def test_scaled_intrinsics_keep_pixel_centres() -> None:
    half = INTR.scaled(320, 240)
    assert half.fx == pytest.approx(262.5)
    assert half.cx == pytest.approx((319.5 + 0.5) / 2 - 0.5)


def test_depth_units() -> None:
    raw = np.array([[0, 1000, 5000]], np.uint16)
    np.testing.assert_allclose(depth_to_metres(raw, "mm"), [[np.nan, 1.0, 5.0]])
    np.testing.assert_allclose(depth_to_metres(raw, DepthUnit.TUM), [[np.nan, 0.2, 1.0]])
    np.testing.assert_allclose(depth_to_metres(raw, 0.002), [[np.nan, 2.0, 10.0]])
    assert depth_to_metres(raw, "mm").dtype == np.float32
    with pytest.raises(ValidationError, match="depth_unit: got 'inch'"):
        depth_to_metres(raw, "inch")
    with pytest.raises(ValidationError, match="depth_scale: got -1.0"):
        depth_to_metres(raw, -1.0)
    with pytest.raises(ValidationError, match=r"depth: got array of shape \(3,\)"):
        depth_to_metres(np.zeros(3, np.uint16), "mm")


def test_from_raw_and_bgr() -> None:
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[..., 0] = 255  # red in RGB
    f = Frame.from_raw(rgb, np.full((480, 640), 1500, np.uint16), INTR, depth_unit="mm",
                       channel_order=ChannelOrder.RGB)
    assert f.bgr()[0, 0].tolist() == [0, 0, 255]
    assert float(f.depth[0, 0]) == pytest.approx(1.5)
    assert f.valid_depth().all()


def test_radial_z_conversion() -> None:
    z = np.full((480, 640), 2.0, np.float32)
    r = z_to_radial(z, INTR)
    assert float(r[240, 320]) == pytest.approx(2.0, abs=1e-5)  # centre ray: the same
    corner = np.sqrt(((0 - 319.5) / 525) ** 2 + ((0 - 239.5) / 525) ** 2 + 1)
    assert float(r[0, 0]) == pytest.approx(2.0 * corner, rel=1e-6)
    np.testing.assert_allclose(radial_to_z(r, INTR), z, rtol=1e-6)
    with pytest.raises(ValidationError, match="radial"):
        radial_to_z(np.zeros((2, 2), np.float32), INTR)


def test_deproject_undoes_the_lens_distortion() -> None:
    import cv2

    dist = (-0.28, 0.09, 0.001, -0.0005, -0.012)  # a wide-angle webcam's kind
    k = Intrinsics(600.0, 600.0, 320.0, 240.0, 640, 480, dist)
    pts = np.array([[0.0, 0.0, 1.0], [0.45, 0.3, 1.0], [-0.5, -0.38, 1.2], [0.2, -0.1, 2.5]])
    kmat = np.array([[600.0, 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]])
    uv = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), kmat, np.array(dist))[0].reshape(-1, 2)
    back = k.deproject(uv[:, 0], uv[:, 1], pts[:, 2])
    np.testing.assert_allclose(back, pts, atol=2e-3)  # within 2 mm at 1-2.5 m
    plain = Intrinsics(600.0, 600.0, 320.0, 240.0, 640, 480).deproject(uv[:, 0], uv[:, 1], pts[:, 2])
    assert np.abs(plain - pts).max() > 0.03  # ignoring the distortion is off by centimetres
    with_nan = k.deproject(np.array([np.nan, uv[1, 0]]), np.array([1.0, uv[1, 1]]), np.array([1.0, 1.0]))
    assert np.isnan(with_nan[0, :2]).all() and np.allclose(with_nan[1], pts[1], atol=2e-3)
