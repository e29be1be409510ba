"""Write a drive as a ROS 1 or ROS 2 bag (``rosbags``): what ``camlidar simulate --bag`` and
the tests use to make recordings like users' ones, with no ROS install.

Images go out as ``sensor_msgs/Image`` (rgb8, or bgr8/mono8/bayer_rggb8 to exercise the
decoders) or ``CompressedImage`` (png); scans as ``PointCloud2`` with float32 x, y, z,
intensity and, where the drive has per-point times, the time field of a chosen driver
(``t``: uint32 ns as Ouster writes it; ``time``: float32 s as Velodyne; ``timestamp``: float64
absolute s as Hesai).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np

from camlidar.data.drive import Drive
from camlidar.errors import InputError

TIME_STYLES = ("t", "time", "timestamp", "none")
ENCODINGS = ("rgb8", "bgr8", "mono8", "bayer_rggb8", "png")


EPOCH_S = 1.7e9  # drive times are shifted to Unix time, as recordings' stamps are


def _stamp_ns(t: float) -> int:
    return int(round((EPOCH_S + t) * 1e9))


def _bayer_rggb(rgb: np.ndarray) -> np.ndarray:
    out = np.empty(rgb.shape[:2], np.uint8)
    out[0::2, 0::2] = rgb[0::2, 0::2, 0]
    out[0::2, 1::2] = rgb[0::2, 1::2, 1]
    out[1::2, 0::2] = rgb[1::2, 0::2, 1]
    out[1::2, 1::2] = rgb[1::2, 1::2, 2]
    return out


def write_bag(drives: dict[str, Drive] | Drive, out: str | os.PathLike, *, ros: int = 2,
              lidar_topic: str = "/lidar/points", encoding: str = "rgb8", time_style: str = "t",
              storage: str = "sqlite3", camera_infos: dict | None = None) -> Path:
    """Write ``drives`` (image topic -> drive sharing one LiDAR: the scans of the first are
    written once) as a bag at ``out`` (ROS 1: a ``.bag`` file; ROS 2: a folder).
    ``camera_infos``: CameraInfo topic -> :class:`~camlidar.geometry.camera.Camera`, one
    message each (plumb_bob)."""
    from rosbags.typesys import Stores, get_typestore

    if isinstance(drives, Drive):
        drives = {"/camera/image_raw": drives}
    if encoding not in ENCODINGS or time_style not in TIME_STYLES:
        raise ValueError(f"encoding must be one of {ENCODINGS}, time_style one of {TIME_STYLES}")
    out = Path(out)
    if out.exists():
        raise InputError(out, "exists already: a bag is written only to a new path")
    # Written beside the target and renamed when complete: an interrupted write leaves no bag.
    partial = out.with_name(f".{out.name}.partial")
    if partial.is_dir():
        shutil.rmtree(partial)
    elif partial.exists():
        partial.unlink()
    ts = get_typestore(Stores.ROS2_HUMBLE if ros == 2 else Stores.ROS1_NOETIC)
    types = ts.types
    time_msg, point_field = types["builtin_interfaces/msg/Time"], types["sensor_msgs/msg/PointField"]

    def header(t_ns: int, frame: str, k: int):
        stamp = time_msg(sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        if ros == 1:
            return types["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id=frame)
        return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    if ros == 2:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(partial, version=8, storage_plugin=plugin)
        serialize = ts.serialize_cdr
    else:
        from rosbags.rosbag1 import Writer

        writer = Writer(partial)
        serialize = ts.serialize_ros1

    img_type = "sensor_msgs/msg/CompressedImage" if encoding == "png" else "sensor_msgs/msg/Image"
    cloud_type = "sensor_msgs/msg/PointCloud2"
    first = next(iter(drives.values()))
    try:
        with writer:
            img_conns = {topic: writer.add_connection(topic, img_type, typestore=ts) for topic in drives}
            pc_conn = writer.add_connection(lidar_topic, cloud_type, typestore=ts)
            for topic, cam in (camera_infos or {}).items():
                info_type = "sensor_msgs/msg/CameraInfo"
                conn = writer.add_connection(topic, info_type, typestore=ts)
                k = np.array([cam.fx, 0, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1], dtype=np.float64)
                p = np.array([cam.fx, 0, cam.cx, 0, 0, cam.fy, cam.cy, 0, 0, 0, 1, 0], dtype=np.float64)
                fields = {"header": header(_stamp_ns(0.0), "camera", 0), "height": cam.height, "width": cam.width,
                          "distortion_model": "plumb_bob", "binning_x": 0, "binning_y": 0,
                          "roi": types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                                         do_rectify=False)}
                if ros == 1:
                    fields.update(D=np.asarray(cam.distortion, np.float64), K=k, R=np.eye(3).ravel(), P=p)
                else:
                    fields.update(d=np.asarray(cam.distortion, np.float64), k=k, r=np.eye(3).ravel(), p=p)
                writer.write(conn, _stamp_ns(0.0), serialize(types[info_type](**fields), info_type))
            for topic, drive in drives.items():
                for k, f in enumerate(drive):
                    t_ns = _stamp_ns(f.image_time if f.image_time is not None else 0.1 * k)
                    rgb = f.load_image()
                    h, w = rgb.shape[:2]
                    frame_id = topic.strip("/").split("/")[0] or "camera"
                    if encoding == "png":
                        ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
                        msg = types[img_type](header=header(t_ns, frame_id, k), format="png",
                                          data=np.frombuffer(buf.tobytes(), np.uint8))
                    else:
                        img = {"rgb8": rgb, "bgr8": rgb[:, :, ::-1], "mono8": cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY),
                               "bayer_rggb8": _bayer_rggb(rgb)}[encoding]
                        img = np.ascontiguousarray(img)
                        ch = 1 if img.ndim == 2 else 3
                        msg = types[img_type](header=header(t_ns, frame_id, k), height=h, width=w, encoding=encoding,
                                          is_bigendian=0, step=w * ch, data=img.reshape(-1).view(np.uint8))
                    writer.write(img_conns[topic], t_ns, serialize(msg, img_type))
            for k, f in enumerate(first):
                t_s = f.scan_time if f.scan_time is not None else 0.1 * k
                t_ns = _stamp_ns(t_s)
                pts, times = f.load_raw()
                fields = [("x", 7), ("y", 7), ("z", 7), ("intensity", 7)]
                cols = [pts[:, i].astype("<f4") for i in range(4)]
                if times is not None and time_style != "none":
                    if time_style == "t":
                        base = float(times.min())  # Ouster's t counts up from the sweep's start
                        t_ns = _stamp_ns(t_s + base)
                        fields.append(("t", 6))
                        cols.append(np.round((times - base) * 1e9).astype("<u4"))
                    elif time_style == "time":
                        fields.append(("time", 7))
                        cols.append(times.astype("<f4"))
                    else:
                        fields.append(("timestamp", 8))
                        cols.append((EPOCH_S + t_s + times).astype("<f8"))
                names = [n for n, _ in fields]
                rec = np.empty(len(pts), dtype=[(n, c.dtype) for n, c in zip(names, cols)])
                for n, c in zip(names, cols):
                    rec[n] = c
                offsets = [rec.dtype.fields[n][1] for n in names]
                msg = types[cloud_type](header=header(t_ns, "lidar", k), height=1, width=len(pts),
                                    fields=[point_field(name=n, offset=o, datatype=d, count=1)
                                            for (n, d), o in zip(fields, offsets)],
                                    is_bigendian=False, point_step=rec.dtype.itemsize,
                                    row_step=rec.dtype.itemsize * len(pts), data=rec.view(np.uint8).reshape(-1),
                                    is_dense=True)
                writer.write(pc_conn, t_ns, serialize(msg, cloud_type))
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True) if partial.is_dir() else partial.unlink(missing_ok=True)
        raise
    os.replace(partial, out)
    return out
