"""Whether Intel's SDK can be imported here, for the tests that play the RealSense bag.

``make test`` on a fresh machine installs the ``realsense`` extra, but the SDK's wheel also
needs the system's libusb-1.0, which pip cannot install: without it (or on a platform Intel
publishes no wheel for) those tests skip, naming why.  CI (``.ci/run``) installs libusb and sets
``RGBD_DETECT_REQUIRE_REALSENSE=1``, so there a missing SDK fails the tests instead.
"""

from __future__ import annotations

import os

import pytest

from service.camera import CameraError
from service.camera.realsense import sdk

REQUIRE_ENV = "RGBD_DETECT_REQUIRE_REALSENSE"


def _sdk_missing() -> str:
    """Why the SDK cannot be imported, or '' when it can."""
    try:
        sdk()
    except CameraError as err:
        return str(err)
    return ""


SDK_MISSING = _sdk_missing()
needs_sdk = pytest.mark.skipif(bool(SDK_MISSING) and not os.environ.get(REQUIRE_ENV),
                               reason=f"{SDK_MISSING} ({REQUIRE_ENV}=1 fails instead)")
