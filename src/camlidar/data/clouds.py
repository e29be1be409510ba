"""Point clouds with any field layout: PCD and PLY files, ROS PointCloud2 messages.

Every reader here returns the cloud's columns by name (a numpy structured array); one function,
:func:`scan_from_columns`, turns them into what the rest of camlidar works on: (N, 4) float32
x, y, z, intensity and the points' times in seconds relative to the scan's stamp. The field
names and units are the drivers' own (what users' recordings hold):

========================  ================================  =================================
field                     drivers                           unit
========================  ================================  =================================
``t``                     Ouster (uint32)                   ns from the stamp
``offset_time``           Livox (uint32)                    ns from the stamp
``time``                  Velodyne (float32)                s from the stamp
``timestamp``             Hesai, Robosense (float64)        s, absolute (Unix time)
========================  ================================  =================================

The rule, so that a driver not listed is read the same way: an integer time field counts
nanoseconds from the stamp; a float field counts seconds, from the stamp when its values are
small (< 1e6 s) and absolute otherwise (the stamp is then subtracted). Intensity is
``intensity``, ``reflectivity``, ``i`` or ``reflectance`` (zero where there is none).
Points with a non-finite coordinate are dropped (organised clouds mark missing returns so).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from camlidar.errors import InputError

CLOUD_SUFFIXES = (".pcd", ".ply")
TIME_FIELDS = ("t", "time", "timestamp", "offset_time", "time_offset")
INTENSITY_FIELDS = ("intensity", "reflectivity", "i", "reflectance")
ABSOLUTE_TIME_S = 1e6  # float times beyond this are absolute (Unix seconds), not offsets
# PointCloud2 datatypes (sensor_msgs/PointField).
POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def time_field(names: Sequence[str]) -> str | None:
    """The per-point time field among ``names`` (None: the cloud has none)."""
    lower = {n.lower(): n for n in names}
    return next((lower[n] for n in TIME_FIELDS if n in lower), None)


def point_times(values: np.ndarray, stamp: float | None) -> np.ndarray:
    """A time field's values as seconds relative to ``stamp`` (see the module's rule)."""
    if np.issubdtype(values.dtype, np.integer):
        return values.astype(np.float64) * 1e-9
    t = values.astype(np.float64)
    finite = t[np.isfinite(t)]
    if len(finite) and np.abs(finite).max() > ABSOLUTE_TIME_S:
        return t - (stamp if stamp is not None else float(np.median(finite)))
    return t


def scan_from_columns(cloud: np.ndarray, stamp: float | None, where: str | os.PathLike
                      ) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 4) float32 x, y, z, intensity and per-point times relative to ``stamp`` (s; None
    when the cloud has no time field) from a structured array; ``where`` names the source in
    errors."""
    names = cloud.dtype.names or ()
    lower = {n.lower(): n for n in names}
    missing = [c for c in "xyz" if c not in lower]
    if missing:
        raise InputError(where, f"the point cloud has no {', '.join(missing)} field "
                                f"(fields: {', '.join(names) or 'none'})")
    xyz = np.stack([cloud[lower[c]].astype(np.float32).ravel() for c in "xyz"], axis=1)
    inten_name = next((lower[n] for n in INTENSITY_FIELDS if n in lower), None)
    inten = (cloud[inten_name].astype(np.float32).ravel() if inten_name is not None
             else np.zeros(len(xyz), np.float32))
    tname = time_field(names)
    times = point_times(cloud[tname].ravel(), stamp) if tname is not None else None
    ok = np.isfinite(xyz).all(axis=1)
    if times is not None:
        ok &= np.isfinite(times)
    if not ok.any():
        raise InputError(where, "the point cloud has no finite points")
    pts = np.concatenate([xyz[ok], inten[ok, None]], axis=1)
    return pts, (times[ok] if times is not None else None)


def read_cloud(path: str | os.PathLike) -> np.ndarray:
    """A PCD (ASCII, binary or binary_compressed, by pypcd4) or PLY (ASCII or binary, by
    trimesh) file's points as a structured array."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "scan file not found")
    if path.stat().st_size == 0:
        raise InputError(path, "the scan is empty")
    suffix = path.suffix.lower()
    try:
        if suffix == ".pcd":
            from pypcd4 import PointCloud

            return PointCloud.from_path(path).pc_data
        if suffix == ".ply":
            import trimesh

            mesh = trimesh.load(path, process=False, file_type="ply")
            raw = (getattr(mesh, "metadata", None) or {}).get("_ply_raw", {}).get("vertex", {}).get("data")
            if raw is None:
                raise InputError(path, "the PLY file has no vertex element")
            if isinstance(raw, dict):  # ASCII PLY: trimesh gives one array per property
                cols = {k: np.asarray(v).ravel() for k, v in raw.items()}
                rec = np.empty(len(next(iter(cols.values()))), dtype=[(k, v.dtype) for k, v in cols.items()])
                for k, v in cols.items():
                    rec[k] = v
                return rec
            return raw
    except InputError:
        raise
    except Exception as exc:  # the readers raise many kinds on a corrupt file; one line says which file
        raise InputError(path, f"cannot read the point cloud ({type(exc).__name__}: {exc})") from None
    raise InputError(path, f"unknown point-cloud format {suffix!r} (expected {', '.join(CLOUD_SUFFIXES)} or .bin)")


def pointcloud2_array(msg, where: str) -> np.ndarray:
    """A sensor_msgs/PointCloud2 message's points as a structured array (any field layout,
    padding and byte order; fields with count > 1 keep their first value)."""
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        code = POINTFIELD_TYPES.get(int(f.datatype))
        if code is None:
            raise InputError(where, f"field {f.name!r} has unknown PointField datatype {f.datatype}")
        if f.name in names or not f.name:
            continue  # some drivers repeat a padding field
        names.append(f.name)
        formats.append(order + code)
        offsets.append(int(f.offset))
    step = int(msg.point_step)
    if step <= 0:
        raise InputError(where, "PointCloud2 with point_step 0")
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})
    width, height, row = int(msg.width), int(msg.height), int(msg.row_step)
    data = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data.tobytes(),
                         dtype=np.uint8)
    if row == width * step or height <= 1:
        n = width * height
        if len(data) < n * step:
            raise InputError(where, f"PointCloud2 holds {len(data)} bytes for {n} points of {step} bytes")
        return np.frombuffer(data[: n * step].tobytes(), dtype=dtype)
    if len(data) < height * row:
        raise InputError(where, f"PointCloud2 holds {len(data)} bytes for {height} rows of {row} bytes")
    rows = [np.frombuffer(data[r * row: r * row + width * step].tobytes(), dtype=dtype) for r in range(height)]
    return np.concatenate(rows)
