"""ROS 1 and ROS 2 bags as drives, through ``rosbags`` (pure Python: no ROS install).

A bag is read in two passes: the message stamps of the image and point-cloud topics first,
which pair each scan with the image nearest in time; then the paired messages are decoded
and written in the generic folder format (:mod:`camlidar.data.drive`) to a temporary folder
that lives as long as the process. Every later step then reads a bag exactly as it reads a
folder: lazily, frame by frame, with the per-point times of the clouds kept (the folder's
``time`` column, seconds from the scan's time, which is the sweep's middle whatever instant the
driver stamped).

Pairing is per scan, not per image: a 30 Hz camera beside a 10 Hz LiDAR would otherwise give
three frames per scan, and the LiDAR odometry needs each scan once. A scan's time for the
pairing is its middle (stamp plus the median of its points' times: drivers stamp a sweep's
start, middle or end); a scan whose nearest image is more than ``max_dt_s`` away (default:
half of a 10 Hz sweep) is left out; fewer than 3 pairs is an error naming both topics.

Messages: ``sensor_msgs/Image`` (mono8, mono16, bgr8, rgb8, bgra8, rgba8, the four 8-bit
Bayer patterns), ``sensor_msgs/CompressedImage`` (jpeg, png), ``sensor_msgs/PointCloud2``
with any field layout (:mod:`camlidar.data.clouds`), ``sensor_msgs/CameraInfo`` (plumb_bob,
rational_polynomial's first five) as an optional starting camera.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from camlidar.data.clouds import pointcloud2_array, scan_from_columns
from camlidar.errors import InputError

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CLOUD = "sensor_msgs/msg/PointCloud2"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
KINDS = {IMAGE: "image", COMPRESSED: "image", CLOUD: "point cloud", CAMERA_INFO: "camera info"}
MAX_DT_S = 0.05
# ROS Bayer names -> OpenCV codes (OpenCV names a pattern by its second row's first pixels,
# as cv_bridge maps them).
BAYER = {"bayer_rggb8": cv2.COLOR_BayerBG2RGB, "bayer_bggr8": cv2.COLOR_BayerRG2RGB,
         "bayer_gbrg8": cv2.COLOR_BayerGR2RGB, "bayer_grbg8": cv2.COLOR_BayerGB2RGB}
CHANNELS = {"mono8": (1, "u1"), "8uc1": (1, "u1"), "mono16": (1, "u2"), "16uc1": (1, "u2"),
            "bgr8": (3, "u1"), "rgb8": (3, "u1"), "8uc3": (3, "u1"), "bgra8": (4, "u1"), "rgba8": (4, "u1"),
            **{k: (1, "u1") for k in BAYER}}


@dataclass(frozen=True)
class BagTopic:
    name: str
    msgtype: str
    count: int
    rate_hz: float | None

    @property
    def kind(self) -> str:
        return KINDS.get(self.msgtype, "other")


def is_bag(path: str | os.PathLike) -> bool:
    """A ROS 1 ``.bag``, a ROS 2 bag folder (with ``metadata.yaml``) or one of its storage files."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.suffix.lower() in BAG_SUFFIXES


def _reader(path: Path):
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:  # pragma: no cover - a core dependency; said plainly if a user removed it
        raise InputError(path, "reading bags needs the 'rosbags' package (pip install rosbags)") from None
    if path.is_file() and path.suffix.lower() in (".db3", ".mcap"):
        if not (path.parent / "metadata.yaml").is_file():
            raise InputError(path, "a ROS 2 bag is the folder holding this file and its metadata.yaml, "
                                   "which is missing")
        path = path.parent
    if path.is_file() and path.stat().st_size == 0:
        raise InputError(path, "the bag is empty")
    if not is_bag(path):
        raise InputError(path, "not a ROS bag (a .bag file, or a ROS 2 bag folder with metadata.yaml)")
    try:
        return AnyReader([path])
    except Exception as exc:
        raise InputError(path, f"cannot read the bag ({type(exc).__name__}: {exc})") from None


def _open(path: Path):
    reader = _reader(path)
    try:
        reader.open()
    except Exception as exc:  # rosbags raises its own kinds for each broken file; one line says which
        raise InputError(path, f"cannot read the bag ({type(exc).__name__}: {exc})") from None
    return reader


def list_topics(path: str | os.PathLike) -> list[BagTopic]:
    """Every topic of the bag with its message type, count and mean rate (from the bag's times)."""
    path = Path(path)
    reader = _open(path)
    try:
        out = []
        for name, info in sorted(reader.topics.items()):
            conns = [c for c in reader.connections if c.topic == name]
            stamps = [t for _, t, _ in reader.messages(connections=conns)] if info.msgcount > 1 else []
            rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9) if len(stamps) > 1 and stamps[-1] > stamps[0] \
                else None
            out.append(BagTopic(name, info.msgtype or "?", int(info.msgcount), rate))
        return out
    finally:
        reader.close()


def _stamp(msg, bag_time_ns: int) -> float:
    """The header stamp in seconds (the bag's receive time where a driver left it at zero)."""
    st = msg.header.stamp
    sec = getattr(st, "sec", getattr(st, "secs", 0))
    nsec = getattr(st, "nanosec", getattr(st, "nsecs", 0))
    t = float(sec) + 1e-9 * float(nsec)
    return t if t > 0 else bag_time_ns * 1e-9


def _topic(reader, path: Path, name: str | None, msgtypes: tuple[str, ...], what: str, option: str):
    """The connections of topic ``name`` (or of the only topic of these types when None)."""
    candidates = sorted({c.topic for c in reader.connections if c.msgtype in msgtypes})
    if name is None:
        if len(candidates) == 1:
            name = candidates[0]
        else:
            listed = ", ".join(candidates) if candidates else "none"
            raise InputError(path, f"name the {what} topic with {option} (the bag's {what} topics: {listed})")
    conns = [c for c in reader.connections if c.topic == name]
    if not conns:
        raise InputError(path, f"no topic {name} (the bag's {what} topics: {', '.join(candidates) or 'none'})")
    if conns[0].msgtype not in msgtypes:
        raise InputError(path, f"topic {name} is {conns[0].msgtype}, not {' or '.join(msgtypes)}")
    return name, conns


def _median_time(msg, stamp: float, where: str) -> float:
    """The median of a cloud's per-point times relative to ``stamp`` (0 without a time field)."""
    from camlidar.data.clouds import point_times, time_field

    cloud = pointcloud2_array(msg, where)
    name = time_field(cloud.dtype.names or ())
    if name is None or not len(cloud):
        return 0.0
    t = point_times(cloud[name], stamp)
    t = t[np.isfinite(t)]
    return float(np.median(t)) if len(t) else 0.0


def decode_image(msg, msgtype: str, where: str) -> np.ndarray:
    """An Image or CompressedImage message as (H, W, 3) uint8 RGB."""
    if msgtype == COMPRESSED:
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(where, f"cannot decode the compressed image (format {msg.format!r})")
        if img.dtype == np.uint16:
            img = (img / 257.0).astype(np.uint8)
        if img.ndim == 2:
            return np.repeat(img[:, :, None], 3, axis=2)
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    enc = str(msg.encoding).lower()
    if enc not in CHANNELS:
        raise InputError(where, f"unknown image encoding {msg.encoding!r} (known: {', '.join(sorted(CHANNELS))})")
    ch, code = CHANNELS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    dtype = np.dtype(code).newbyteorder(">" if msg.is_bigendian else "<")
    row = w * ch * dtype.itemsize
    data = np.frombuffer(bytes(msg.data), np.uint8)
    if step < row or len(data) < h * step:
        raise InputError(where, f"image data of {len(data)} bytes does not hold {h} rows of {w} {enc} pixels")
    img = np.ascontiguousarray(data[: h * step].reshape(h, step)[:, :row]).view(dtype).reshape(h, w, ch)
    if dtype.itemsize == 2:
        img = (img.astype(np.float32) / 257.0).astype(np.uint8)
    if enc in BAYER:
        return cv2.cvtColor(img[:, :, 0], BAYER[enc])
    if ch == 1:
        return np.repeat(img, 3, axis=2)
    if enc.startswith("bgr") or enc == "8uc3":
        return np.ascontiguousarray(img[:, :, 2::-1])
    return np.ascontiguousarray(img[:, :, :3])


def pair_scans(scan_times: np.ndarray, image_times: np.ndarray, max_dt_s: float) -> list[tuple[int, int]]:
    """(scan, image) index pairs: each scan with the image nearest in time, within ``max_dt_s``,
    each image at most once (the nearer scan keeps it)."""
    if not len(image_times):
        return []
    order = np.argsort(image_times)
    sorted_t = image_times[order]
    best: dict[int, tuple[float, int]] = {}
    for k, t in enumerate(scan_times):
        j = int(np.searchsorted(sorted_t, t))
        cands = [c for c in (j - 1, j) if 0 <= c < len(sorted_t)]
        c = min(cands, key=lambda c: abs(sorted_t[c] - t))
        dt = abs(sorted_t[c] - t)
        img = int(order[c])
        if dt <= max_dt_s and (img not in best or dt < best[img][0]):
            best[img] = (dt, k)
    return sorted(((k, img) for img, (_, k) in best.items()), key=lambda p: p[0])


def extract(path: str | os.PathLike, out: str | os.PathLike, *, image_topic: str | None = None,
            lidar_topic: str | None = None, max_dt_s: float = MAX_DT_S,
            on_frame: Callable[[int, int], None] | None = None) -> dict:
    """Write the bag's paired frames to ``out`` in the generic folder format; returns what was
    read (topics, counts, pairs, the pairing's largest time difference)."""
    path, out = Path(path), Path(out)
    reader = _open(path)
    try:
        image_topic, img_conns = _topic(reader, path, image_topic, (IMAGE, COMPRESSED), "image", "--image-topic")
        lidar_topic, pc_conns = _topic(reader, path, lidar_topic, (CLOUD,), "point-cloud", "--lidar-topic")
        stamps: dict[str, list[float]] = {image_topic: [], lidar_topic: []}
        centres: list[float] = []  # a scan's middle: stamp + median point time (drivers stamp start, middle or end)
        for conn, t_ns, raw in reader.messages(connections=img_conns + pc_conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamps[conn.topic].append(_stamp(msg, t_ns))
            if conn.topic == lidar_topic:
                centres.append(stamps[lidar_topic][-1] + _median_time(msg, stamps[lidar_topic][-1], conn.topic))
        img_t, scan_t = np.array(stamps[image_topic]), np.array(stamps[lidar_topic])
        if not len(img_t) or not len(scan_t):
            empty = image_topic if not len(img_t) else lidar_topic
            raise InputError(path, f"topic {empty} has no messages")
        pairs = pair_scans(np.array(centres), img_t, max_dt_s)
        if len(pairs) < 3:
            nearest = min(abs(img_t - s).min() for s in centres)
            raise InputError(path, f"only {len(pairs)} scans of {lidar_topic} have an image of {image_topic} within "
                                   f"{1000 * max_dt_s:.0f} ms (the nearest pair is {1000 * nearest:.0f} ms apart): "
                                   "calibration needs at least 3")
        scan_index = {k: n for n, (k, _) in enumerate(pairs)}
        image_index = {i: n for n, (_, i) in enumerate(pairs)}
        (out / "images").mkdir(parents=True)
        (out / "scans").mkdir()
        counters = {image_topic: -1, lidar_topic: -1}
        has_time: list[bool] = []
        done = 0
        for conn, _, raw in reader.messages(connections=img_conns + pc_conns):
            counters[conn.topic] += 1
            k = counters[conn.topic]
            where = f"{path}: {conn.topic} message {k}"
            if conn.topic == image_topic and k in image_index:
                rgb = decode_image(reader.deserialize(raw, conn.msgtype), conn.msgtype, where)
                cv2.imwrite(str(out / "images" / f"{image_index[k]:06d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            elif conn.topic == lidar_topic and k in scan_index:
                msg = reader.deserialize(raw, conn.msgtype)
                # Times from the sweep's middle, which becomes the scan's time: what the odometry's
                # first pass assumes of a scan registered as recorded (an Ouster stamps the start:
                # kept there, a simulated drive's compensated scans moved by up to 8 cm).
                pts, times = scan_from_columns(pointcloud2_array(msg, where), float(scan_t[k]), where)
                if times is not None:
                    times = times - (centres[k] - float(scan_t[k]))
                has_time.append(times is not None)
                if has_time[-1] != has_time[0]:
                    raise InputError(path, f"some point clouds of {lidar_topic} have a per-point time field and "
                                           "some do not")
                cols = [pts] if times is None else [pts, times[:, None].astype(np.float32)]
                np.ascontiguousarray(np.concatenate(cols, axis=1), dtype=np.float32).tofile(
                    out / "scans" / f"{scan_index[k]:06d}.bin")
            else:
                continue
            done += 1
            if on_frame is not None:
                on_frame(done, 2 * len(pairs))
    finally:
        reader.close()
    with open(out / "timestamps.txt", "w") as fh:
        for k, i in pairs:
            fh.write(f"{img_t[i]:.9f} {centres[k]:.9f}\n")
    fields = "[x, y, z, intensity, time]" if all(has_time) else "[x, y, z, intensity]"
    (out / "lidar.yaml").write_text(f"fields: {fields}\n")
    return {"bag": str(path), "image_topic": image_topic, "lidar_topic": lidar_topic, "images": int(len(img_t)),
            "scans": int(len(scan_t)), "pairs": len(pairs), "point_times": bool(all(has_time)),
            "max_pair_dt_s": float(max(abs(img_t[i] - centres[k]) for k, i in pairs))}


def open_bag(path: str | os.PathLike, *, image_topic: str | None = None, lidar_topic: str | None = None,
             max_dt_s: float = MAX_DT_S):
    """The bag as a :class:`~camlidar.data.drive.Drive` (frames extracted to a temporary folder
    removed when the process ends; the drive's root is the bag, which messages name)."""
    from camlidar.data.drive import Drive, open_folder

    tmp = Path(tempfile.mkdtemp(prefix="camlidar-bag-"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    try:
        info = extract(path, tmp / "drive", image_topic=image_topic, lidar_topic=lidar_topic, max_dt_s=max_dt_s)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    folder = open_folder(tmp / "drive")
    return Drive(Path(path).stem, Path(path), folder.frames, f"ros bag ({info['pairs']} pairs)")


def camera_info(path: str | os.PathLike, topic: str):
    """The first CameraInfo message of ``topic`` as a :class:`~camlidar.geometry.camera.Camera`."""
    from camlidar.geometry.camera import Camera

    path = Path(path)
    reader = _open(path)
    try:
        _, conns = _topic(reader, path, topic, (CAMERA_INFO,), "camera info", "--camera-info-topic")
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            k = np.asarray(getattr(msg, "k", getattr(msg, "K", None)), dtype=np.float64).reshape(3, 3)
            d = np.zeros(5)
            dist = np.asarray(getattr(msg, "d", getattr(msg, "D", [])), dtype=np.float64)
            d[: min(5, len(dist))] = dist[:5]
            if k[0, 0] <= 0 or k[1, 1] <= 0:
                raise InputError(path, f"{topic}: the camera info has no focal length (K is zero: uncalibrated)")
            return Camera(k[0, 0], k[1, 1], k[0, 2], k[1, 2], d, width=int(msg.width), height=int(msg.height))
    finally:
        reader.close()
    raise InputError(path, f"topic {topic} has no messages")
