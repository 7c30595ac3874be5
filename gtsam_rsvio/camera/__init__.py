"""Camera models: pinhole with radial-tangential or equidistant (Kannala-Brandt) distortion."""

from gtsam_rsvio.camera.models import (  # noqa: F401
    CameraModel,
    EquidistantCamera,
    PinholeCamera,
    RadTanCamera,
    make_camera,
)
