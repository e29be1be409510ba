"""camlidar: target-less joint intrinsic and extrinsic camera-LiDAR calibration."""

# Before the imports: modules imported below may read it.
__version__ = "0.1.0"

from camlidar.data.calibration import Calibration  # noqa: E402
from camlidar.errors import CamlidarError, InputError  # noqa: E402
from camlidar.geometry.camera import Camera  # noqa: E402

__all__ = ["Calibration", "Camera", "CamlidarError", "InputError", "__version__"]


def __getattr__(name: str):
    # Heavy parts (scipy solver, torch network) are imported on first use so that
    # `import camlidar` and `camlidar --help` stay fast.
    if name == "joint_optimize":
        from camlidar.optimize.joint import joint_optimize

        return joint_optimize
    raise AttributeError(f"module 'camlidar' has no attribute {name!r}")
