"""ROS 1 and ROS 2 bags written with rosbags from a simulated drive, read back as drives, listed,
refused when broken, and calibrated."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from camlidar.data.bag import list_topics, pair_scans
from camlidar.data.bag_write import EPOCH_S, write_bag
from camlidar.data.dataset import open_dataset
from camlidar.data.drive import open_folder
from camlidar.errors import InputError
from camlidar.sim.drive import simulate_drive
from fixtures.faults import FAST_CALIBRATE, assert_refused, listing, run_cli


@pytest.fixture(scope="module")
def sim4(tmp_path_factory) -> Path:
    """4 frames with rolling sweeps (per-point times), ~15 s."""
    return simulate_drive(tmp_path_factory.mktemp("bag") / "d", frames=4, seed=7, progress=False)


def _same_frames(bag_drive, folder_drive, *, image_tol: float = 0.0, times: bool = True) -> None:
    assert len(bag_drive) == len(folder_drive)
    for f, g in zip(bag_drive, folder_drive):
        a, b = f.load_image().astype(int), g.load_image().astype(int)
        assert a.shape == b.shape and np.abs(a - b).mean() <= image_tol
        (pa, ta), (pb, tb) = f.load_raw(), g.load_raw()
        assert np.array_equal(pa, pb)
        assert abs(f.image_time - (g.image_time + EPOCH_S)) < 1e-6
        if times:
            # absolute point times agree whichever stamp the driver style used
            assert np.abs((ta + f.scan_time) - (tb + g.scan_time + EPOCH_S)).max() < 1e-5
            # whatever the driver stamped, the scan's time is its sweep's middle, as simulated
            assert abs(f.scan_time - (g.scan_time + EPOCH_S)) < 2e-3
        else:
            assert ta is None and f.point_times_from == "none"


@pytest.mark.parametrize("ros, encoding, time_style, storage", [
    (2, "rgb8", "t", "sqlite3"), (1, "bgr8", "time", "-"), (2, "png", "timestamp", "mcap"),
    (1, "bayer_rggb8", "none", "-"),
])
def test_a_bag_reads_back_as_the_drive_it_was_written_from(sim4, tmp_path, ros, encoding, time_style, storage):
    src = open_folder(sim4)
    bag = write_bag(src, tmp_path / ("b.bag" if ros == 1 else "b"), ros=ros, encoding=encoding,
                    time_style=time_style, storage=storage)
    drive = open_dataset(bag)
    assert drive.root == bag and len(drive) == 4
    # Bayer: demosaicing a mosaic of the image gives it back to within a grey level or so.
    _same_frames(drive, src, image_tol=2.0 if encoding.startswith("bayer") else 0.0, times=time_style != "none")
    if time_style != "none":
        assert drive[0].point_times_from == "time column"


def test_topics_lists_kinds_counts_and_rates(sim4, tmp_path, capsys):
    src = open_folder(sim4)
    bag = write_bag({"/front/image": src, "/left/image": src}, tmp_path / "two", ros=2)
    topics = {t.name: t for t in list_topics(bag)}
    assert set(topics) == {"/front/image", "/left/image", "/lidar/points"}
    assert topics["/lidar/points"].kind == "point cloud" and topics["/lidar/points"].count == 4
    assert topics["/front/image"].rate_hz == pytest.approx(10.0, rel=0.01)
    res = run_cli(["topics", bag], capsys)
    assert res.rc == 0 and "/lidar/points" in res.out and "10.0 Hz" in res.out
    lines = res.out.splitlines()
    assert "image" in lines[1] and "point cloud" in lines[-1]  # image topics first
    # Two image topics: the user must say which.
    with pytest.raises(InputError, match="name the image topic with --image-topic"):
        open_dataset(bag)
    assert len(open_dataset(bag, image_topic="/left/image")) == 4


@pytest.mark.parametrize("ros", [1, 2])
def test_camera_info_gives_the_lens(sim4, tmp_path, ros):
    from camlidar.data.bag import camera_info
    from camlidar.data.calibration import Calibration

    gt = Calibration.load(sim4 / "ground_truth.yaml").camera
    bag = write_bag(open_folder(sim4), tmp_path / ("c.bag" if ros == 1 else "c"), ros=ros,
                    camera_infos={"/camera/camera_info": gt})
    cam = camera_info(bag, "/camera/camera_info")
    assert np.allclose(cam.params, gt.params) and (cam.width, cam.height) == (gt.width, gt.height)
    assert {t.name: t.kind for t in list_topics(bag)}["/camera/camera_info"] == "camera info"
    with pytest.raises(InputError, match="topic /lidar/points is sensor_msgs/msg/PointCloud2"):
        camera_info(bag, "/lidar/points")


def test_pairing_takes_each_scan_with_its_nearest_image_once():
    images = np.arange(0, 1.0, 1 / 30)  # 30 Hz camera beside a 10 Hz LiDAR
    scans = np.arange(0.01, 1.0, 0.1)
    pairs = pair_scans(scans, images, 0.05)
    assert [k for k, _ in pairs] == list(range(10))
    assert all(abs(images[i] - scans[k]) <= 1 / 60 for k, i in pairs)
    assert pair_scans(scans + 0.5, images[:3], 0.05) == []


def test_bad_recordings_are_refused_in_one_line(sim4, tmp_path, capsys):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    src = open_folder(sim4)
    bag = write_bag(src, tmp_path / "ok", ros=2)
    out = tmp_path / "out"
    cases = [
        (["calibrate", bag, "--out", out, "--lidar-topic", "/nope"], ["no topic /nope"]),
        (["calibrate", bag, "--out", out, "--lidar-topic", "/camera/image_raw"], ["is sensor_msgs/msg/Image"]),
        (["calibrate", bag, "--out", out, "--image-topic", "/lidar/points"], ["not sensor_msgs/msg/Image"]),
        (["calibrate", sim4, "--out", out, "--image-topic", "/x"], ["apply to ROS bags only"]),
    ]
    empty = tmp_path / "empty.bag"
    empty.write_bytes(b"")
    cases.append((["calibrate", empty, "--out", out], ["the bag is empty"]))
    broken = tmp_path / "broken.bag"
    broken.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    cases.append((["calibrate", broken, "--out", out], ["cannot read the bag"]))
    # Images an hour after the scans: no pair.
    late = open_folder(sim4)
    for f in late.frames:
        f.image_time += 3600.0
    cases.append((["calibrate", write_bag({"/cam": late}, tmp_path / "late", ros=2, lidar_topic="/pts"), "--out",
                   out], ["within 50 ms", "/pts", "/cam"]))
    # An encoding nobody decodes.
    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = ts.types
    odd = tmp_path / "odd"
    with Writer(odd, version=8) as w:
        ci = w.add_connection("/cam", "sensor_msgs/msg/Image", typestore=ts)
        pc = w.add_connection("/pts", "sensor_msgs/msg/PointCloud2", typestore=ts)
        for k in range(4):
            t_ns = int((EPOCH_S + 0.1 * k) * 1e9)
            hdr = types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=t_ns // 10**9,
                                                                                nanosec=t_ns % 10**9), frame_id="c")
            img = types["sensor_msgs/msg/Image"](header=hdr, height=2, width=2, encoding="yuv422", is_bigendian=0,
                                             step=4, data=np.zeros(8, np.uint8))
            w.write(ci, t_ns, ts.serialize_cdr(img, "sensor_msgs/msg/Image"))
            pf = [types["sensor_msgs/msg/PointField"](name=n, offset=4 * i, datatype=7, count=1)
                  for i, n in enumerate("xyz")]
            cloud = types["sensor_msgs/msg/PointCloud2"](header=hdr, height=1, width=1, fields=pf, is_bigendian=False,
                                                     point_step=12, row_step=12,
                                                     data=np.ones(3, "<f4").view(np.uint8), is_dense=True)
            w.write(pc, t_ns, ts.serialize_cdr(cloud, "sensor_msgs/msg/PointCloud2"))
    cases.append((["calibrate", odd, "--out", out], ["unknown image encoding 'yuv422'", "/cam message 0"]))
    for args, needles in cases:
        assert_refused(run_cli(args, capsys), *needles, out=out)
    assert listing(out) == set()


@pytest.mark.slow
def test_calibrate_reads_a_bag_as_it_reads_the_folder(sim4, tmp_path, capsys):
    """The same run on the folder and on its ROS 1 bag, motion compensation on: the same result
    to a fraction of a millimetre (the bag's images are lossless, its clouds the same float32
    points, its times the folder's plus the epoch; the compensated scans differ by ~1 mm)."""
    gt = sim4 / "ground_truth.yaml"
    bag = write_bag(open_folder(sim4), tmp_path / "d.bag", ros=1)
    outs = {}
    for name, src in (("folder", sim4), ("bag", bag)):
        outs[name] = tmp_path / name
        fast = [a for a in FAST_CALIBRATE if a != "--no-motion-compensation"]
        res = run_cli(["calibrate", src, "--out", outs[name], "--init", gt, *fast], capsys)
        assert res.rc in (0, 3), res.err
    from camlidar.data.calibration import Calibration

    a, b = (Calibration.load(outs[n] / "calibration.yaml") for n in ("folder", "bag"))
    assert np.abs(a.T_cam_lidar[:3, 3] - b.T_cam_lidar[:3, 3]).max() < 1e-3
    assert np.abs(a.T_cam_lidar[:3, :3] - b.T_cam_lidar[:3, :3]).max() < 1e-4
    assert np.abs(a.camera.params[:4] - b.camera.params[:4]).max() < 0.05
    log = (outs["bag"] / "log.json").read_text()
    assert str(bag) in log
