"""Camera model, rigid transforms and image remapping."""

from camlidar.geometry.camera import PARAM_NAMES, Camera, max_valid_radius
from camlidar.geometry.remap import remap_image, remap_maps, undistort_image

__all__ = ["PARAM_NAMES", "Camera", "max_valid_radius", "remap_image", "remap_maps", "undistort_image"]
