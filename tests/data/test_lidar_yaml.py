"""The generic format's lidar.yaml: per-point time columns, sweep models, bad files."""

import numpy as np
import pytest

from camlidar.data.drive import open_folder, write_scan
from camlidar.errors import InputError


def _folder(tmp_path, columns: int = 5, lidar_yaml: str | None = None):
    (tmp_path / "images").mkdir()
    (tmp_path / "scans").mkdir()
    import cv2

    for i in range(2):
        cv2.imwrite(str(tmp_path / "images" / f"{i:06d}.png"), np.zeros((4, 6, 3), np.uint8))
        pts = np.zeros((3, columns), np.float32)
        pts[:, 0] = [1.0, 2.0, 3.0]
        if columns >= 5:
            pts[:, 4] = [-0.01, 0.0, 0.02]
        write_scan(tmp_path / "scans" / f"{i:06d}.bin", pts)
    (tmp_path / "timestamps.txt").write_text("0.0 0.0\n0.1 0.1\n")
    if lidar_yaml is not None:
        (tmp_path / "lidar.yaml").write_text(lidar_yaml)
    return tmp_path


def test_time_column_is_read(tmp_path):
    d = open_folder(_folder(tmp_path, 5, "fields: [x, y, z, intensity, time]\n"))
    pts, t = d[0].load_raw()
    assert pts.shape == (3, 4)
    np.testing.assert_allclose(t, [-0.01, 0.0, 0.02], atol=1e-7)
    assert d[0].point_times_from == "time column"


def test_without_lidar_yaml_scans_are_taken_as_compensated(tmp_path):
    d = open_folder(_folder(tmp_path, 4))
    assert d[0].load_raw()[1] is None and d[0].point_times_from == "none"


def test_sweep_model_times_scans_without_a_time_column(tmp_path):
    d = open_folder(_folder(tmp_path, 4, "sweep: {period_s: 0.1, spin: -1, start_azimuth_deg: 180, "
                                          "stamp_fraction: 0.5}\n"))
    _, t = d[0].load_raw()
    np.testing.assert_allclose(t, 0.0, atol=1e-9)  # all points straight ahead: the middle of the sweep
    assert d[0].point_times_from == "azimuth model"


@pytest.mark.parametrize("text, words", [
    ("fields: [y, x, z]\n", "starting with x, y, z"),
    ("fields: [x, y, z, intensity, time]\ncolour: red\n", "unknown key"),
    ("sweep: {period_s: 0, spin: -1}\n", "period_s > 0"),
    ("fields: [x, y, z\n", "malformed YAML at line"),
])
def test_bad_lidar_yaml_names_the_file(tmp_path, text, words):
    with pytest.raises(InputError) as e:
        open_folder(_folder(tmp_path, 5, text))
    assert "lidar.yaml" in str(e.value) and words in str(e.value)


def test_columns_must_match_the_declared_fields(tmp_path):
    d = open_folder(_folder(tmp_path, 4, "fields: [x, y, z, intensity, time]\n"))
    with pytest.raises(InputError, match="multiple of 5"):
        d[0].load_raw()


def test_an_image_of_another_size_is_named_when_the_sizes_are_checked(tmp_path):
    import cv2

    d = _folder(tmp_path, 4)
    assert d is not None
    drive = open_folder(tmp_path)
    assert drive.check_image_sizes() == (6, 4)
    cv2.imwrite(str(tmp_path / "images" / "000001.png"), np.zeros((2, 3, 3), np.uint8))
    with pytest.raises(InputError, match=r"000001.png.*3x2 but the drive's first image \(000000.png\) is 6x4"):
        drive.check_image_sizes()
    cv2.imwrite(str(tmp_path / "images" / "000001.png"), np.zeros((4, 6, 3), np.uint16))  # 16 bit, same size
    assert drive.check_image_sizes() == (6, 4)
