"""The ``camlidar`` command line: a thin typer layer over the Python API.

Each command parses its options and calls one function of the package; heavy modules
are imported inside the commands so that ``camlidar --help`` stays fast. Errors the user
can cause (:class:`~camlidar.errors.CamlidarError`) print one line and exit with code 2.
"""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from camlidar.errors import CamlidarError

app = typer.Typer(
    name="camlidar",
    help="Target-less joint intrinsic and extrinsic camera-LiDAR calibration.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
evaluate_app = typer.Typer(help="Measure accuracy against ground truth.", no_args_is_help=True)
app.add_typer(evaluate_app, name="evaluate")


@app.command()
def inspect(
    calibration: Path = typer.Argument(..., help="A calibration.yaml file."),
) -> None:
    """Check a calibration.yaml: parse it, report the lens's valid radius and plausibility."""
    from camlidar.data.calibration import Calibration

    calib = Calibration.load(calibration)
    if calib.camera is not None:
        cam = calib.camera
        typer.echo(f"camera {cam.width}x{cam.height}: fx={cam.fx:.3f} fy={cam.fy:.3f} cx={cam.cx:.3f} cy={cam.cy:.3f}")
        typer.echo(f"  distortion [k1 k2 p1 p2 k3] = {list(cam.distortion)}")
        typer.echo(f"  r_max = {cam.r_max:.4f}")
        problems = cam.plausibility()
        typer.echo("  lens: plausible" if not problems else "  lens: " + "; ".join(problems))
    if calib.T_cam_lidar is not None:
        from camlidar.geometry.transforms import matrix_to_rotvec

        rv = matrix_to_rotvec(calib.T_cam_lidar[:3, :3])
        typer.echo(f"lidar_to_camera: rotation {float(sum(rv**2) ** 0.5) * 57.29577951308232:.3f} deg, "
                   f"translation {[round(float(v), 4) for v in calib.T_cam_lidar[:3, 3]]} m")


def main(argv: list[str] | None = None) -> int:
    try:
        app(args=argv, standalone_mode=False)
    except CamlidarError as exc:
        typer.echo(f"camlidar: error: {exc}", err=True)
        return 2
    except KeyboardInterrupt:
        typer.echo("camlidar: interrupted", err=True)
        return 130
    except typer.Exit as exc:
        return exc.exit_code
    except Exception as exc:  # click's usage errors
        import click

        if isinstance(exc, click.exceptions.ClickException):
            exc.show()
            return exc.exit_code
        if isinstance(exc, click.exceptions.Abort):
            return 1
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main())


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())
