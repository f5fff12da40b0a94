"""ROS messages to numpy: images, point clouds, joint states, GNSS fixes, IMU headings, odometry.

Each function takes a message deserialised by rosbags (the same attribute names for ROS 1 and ROS 2)
and the topic it came from, which every error names.
"""

from __future__ import annotations

import math
import zlib

import cv2
import numpy as np

from ..errors import InputDataError

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CLOUD_TYPES = ("sensor_msgs/msg/PointCloud2",)
JOINT_TYPES = ("sensor_msgs/msg/JointState",)
FIX_TYPES = ("sensor_msgs/msg/NavSatFix",)
IMU_TYPES = ("sensor_msgs/msg/Imu",)
ODOMETRY_TYPES = ("nav_msgs/msg/Odometry",)

# sensor_msgs/PointField datatypes.
_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def header_stamp_ns(msg) -> int:
    """The header stamp in ns since the epoch (0 when the publisher left it unset)."""
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def grey_png(msg) -> tuple[int, int, bytes] | None:
    """Width, height and bytes of a CompressedImage that already is an 8-bit grey PNG with every chunk intact.

    The chunk CRCs are checked (and the chunks must run from IHDR to IEND), which finds a damaged image
    without inflating it: such a PNG is stored as it came. Anything else returns None and is decoded.
    """
    if not hasattr(msg, "format"):
        return None
    data = np.asarray(msg.data, dtype=np.uint8).tobytes()
    if data[:8] != _PNG_MAGIC or len(data) < 8 + 25:
        return None
    pos, first, end = 8, True, False
    while pos + 12 <= len(data):
        n = int.from_bytes(data[pos : pos + 4], "big")
        kind = data[pos + 4 : pos + 8]
        if pos + 12 + n > len(data) or (first and kind != b"IHDR"):
            return None
        body = data[pos + 8 : pos + 8 + n]
        if zlib.crc32(kind + body) != int.from_bytes(data[pos + 8 + n : pos + 12 + n], "big"):
            return None
        if first:
            w, h = int.from_bytes(body[0:4], "big"), int.from_bytes(body[4:8], "big")
            depth, colour = body[8], body[9]
            if depth != 8 or colour != 0 or w == 0 or h == 0:
                return None
            first = False
        pos += 12 + n
        if kind == b"IEND":
            end = True
            break
    return (w, h, data) if end and pos == len(data) else None


def decode_image(msg, topic: str) -> tuple[np.ndarray, bytes | None]:
    """An Image or CompressedImage as an 8-bit grey ``(H, W)`` array, and the PNG bytes when they already are one.

    Image encodings mono8, mono16, bgr8, rgb8 (also bgra8/rgba8); CompressedImage in PNG or JPEG. 16-bit
    grey keeps its top 8 bits (divided by 256), colour becomes grey with OpenCV's BT.601 weights. The
    second value lets the writer store an 8-bit grey PNG as it came instead of encoding it again.
    """
    if hasattr(msg, "format"):
        data = np.asarray(msg.data, dtype=np.uint8)
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if img is None:
            raise InputDataError(
                f"topic {topic}: CompressedImage ({msg.format!r}) could not be decoded as PNG or JPEG"
            )
        png = (
            data.tobytes()
            if img.ndim == 2 and img.dtype == np.uint8 and data[:8].tobytes() == _PNG_MAGIC
            else None
        )
        return _grey8(img, topic, "bgr"), png
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    enc = str(msg.encoding).lower()
    channels, dtype = {
        "mono8": (1, np.uint8),
        "8uc1": (1, np.uint8),
        "mono16": (1, np.uint16),
        "16uc1": (1, np.uint16),
        "bgr8": (3, np.uint8),
        "rgb8": (3, np.uint8),
        "bgra8": (4, np.uint8),
        "rgba8": (4, np.uint8),
    }.get(enc, (0, None))
    if dtype is None:
        raise InputDataError(
            f"topic {topic}: image encoding {msg.encoding!r} is not supported (mono8, mono16, bgr8, rgb8)"
        )
    item = np.dtype(dtype).itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or step < w * channels * item or data.size < h * step:
        raise InputDataError(
            f"topic {topic}: image of {w}x{h} {enc} with step {step} does not fit its {data.size} bytes"
        )
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    # Rows may be padded beyond width * channels: view each row, then crop.
    rows = data[: h * step].reshape(h, step)[:, : w * channels * item]
    img = (
        np.ascontiguousarray(rows).view(dt).reshape(h, w, channels)
        if channels > 1
        else np.ascontiguousarray(rows).view(dt).reshape(h, w)
    )
    return _grey8(
        img.astype(dt.newbyteorder("="), copy=False), topic, "rgb" if enc.startswith("rgb") else "bgr"
    ), None


def _grey8(img: np.ndarray, topic: str, order: str) -> np.ndarray:
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise InputDataError(f"topic {topic}: image depth {img.dtype} is not supported (8 or 16 bit)")
    if img.ndim == 3:
        c = img.shape[2]
        if c == 1:
            img = img[:, :, 0]
        elif c in (3, 4):
            code = {
                ("bgr", 3): cv2.COLOR_BGR2GRAY,
                ("rgb", 3): cv2.COLOR_RGB2GRAY,
                ("bgr", 4): cv2.COLOR_BGRA2GRAY,
                ("rgb", 4): cv2.COLOR_RGBA2GRAY,
            }[(order, c)]
            img = cv2.cvtColor(np.ascontiguousarray(img), code)
        else:
            raise InputDataError(f"topic {topic}: images with {c} channels are not supported")
    return np.ascontiguousarray(img)


def cloud_dtype(msg, topic: str) -> np.dtype:
    """The numpy structured dtype of one PointCloud2 point, built from the fields the message declares."""
    names, formats, offsets = [], [], []
    order = ">" if msg.is_bigendian else "<"
    for f in msg.fields:
        if f.datatype not in _FIELD_TYPES:
            raise InputDataError(
                f"topic {topic}: PointCloud2 field {f.name!r} has unknown datatype {f.datatype}"
            )
        if f.name in names:
            raise InputDataError(f"topic {topic}: PointCloud2 field {f.name!r} is declared twice")
        base = np.dtype(order + _FIELD_TYPES[f.datatype])
        count = int(f.count) if int(f.count) > 0 else 1
        names.append(str(f.name))
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(int(f.offset))
    step = int(msg.point_step)
    try:
        return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})
    except ValueError as err:
        raise InputDataError(
            f"topic {topic}: PointCloud2 fields do not fit its point_step {step} ({err})"
        ) from err


def decode_cloud(msg, topic: str) -> dict[str, np.ndarray]:
    """A PointCloud2 as float64 columns ``x y z`` and, when present, ``intensity`` and ``ring``.

    Any field order, padding and datatypes the message declares; decoded in one ``np.frombuffer`` with a
    structured dtype. Row padding (``row_step`` > ``width * point_step``) is skipped.
    """
    have = [f.name for f in msg.fields]
    missing = [k for k in ("x", "y", "z") if k not in have]
    if missing:
        raise InputDataError(
            f"topic {topic}: PointCloud2 has no {'/'.join(missing)} field (fields: {', '.join(have) or 'none'})"
        )
    dt = cloud_dtype(msg, topic)
    h, w = int(msg.height), int(msg.width)
    row_step = int(msg.row_step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if row_step < w * dt.itemsize or data.size < h * row_step:
        raise InputDataError(
            f"topic {topic}: PointCloud2 of {h}x{w} points of {dt.itemsize} bytes does not fit its {data.size} bytes"
        )
    if h * w == 0:
        rec = np.zeros(0, dtype=dt)
    elif row_step == w * dt.itemsize:
        rec = np.frombuffer(data, dtype=dt, count=h * w)
    else:
        rows = data[: h * row_step].reshape(h, row_step)[:, : w * dt.itemsize]
        rec = np.frombuffer(np.ascontiguousarray(rows), dtype=dt, count=h * w)
    out = {}
    for k in ("x", "y", "z", "intensity", "ring"):
        if k in have:
            col = rec[k]
            if col.ndim != 1:
                raise InputDataError(f"topic {topic}: PointCloud2 field {k!r} has a count > 1")
            out[k] = col.astype(np.float64)
    return out


def joint_positions(msg, names: tuple[str, ...], topic: str) -> np.ndarray:
    """Positions (rad, as REP 103) of the named joints, in that order; an error names the joints that are absent."""
    have = list(msg.name)
    pos = np.asarray(msg.position, dtype=np.float64)
    if len(pos) != len(have):
        raise InputDataError(f"topic {topic}: JointState has {len(have)} names but {len(pos)} positions")
    index = {n: i for i, n in enumerate(have)}
    missing = [n for n in names if n not in index]
    if missing:
        raise InputDataError(
            f"topic {topic}: JointState has no joint {', '.join(missing)} (it has: {', '.join(have) or 'none'})"
        )
    return pos[[index[n] for n in names]]


def navsat_fix(msg) -> tuple[float, float, float, int, np.ndarray]:
    """Latitude (deg), longitude (deg), ellipsoidal height (m), NavSatStatus and the ENU covariance ``(3, 3)`` (m2).

    The covariance is NaN when the message's covariance type is UNKNOWN (0).
    """
    cov = np.asarray(msg.position_covariance, dtype=np.float64).reshape(3, 3)
    if int(msg.position_covariance_type) == 0:
        cov = np.full((3, 3), np.nan)
    return float(msg.latitude), float(msg.longitude), float(msg.altitude), int(msg.status.status), cov


def imu_yaw(msg, topic: str) -> tuple[float, float]:
    """ENU yaw (rad, counter-clockwise from east, REP 103) of an Imu's orientation and its variance (rad2, NaN if unknown)."""
    cov = np.asarray(msg.orientation_covariance, dtype=np.float64)
    # REP 145: orientation_covariance[0] = -1 means "no orientation"; 0 everywhere means "unknown".
    if cov[0] < 0:
        raise InputDataError(
            f"topic {topic}: the Imu reports no orientation (orientation_covariance[0] = -1)"
        )
    q = msg.orientation
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    if not math.isfinite(x * y * z * w) or x * x + y * y + z * z + w * w < 1e-12:
        raise InputDataError(f"topic {topic}: the Imu orientation is not a rotation ({x}, {y}, {z}, {w})")
    yaw = math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)
    var = float(cov[8]) if np.any(cov != 0) else float("nan")
    return yaw, var


def odometry_twist(msg) -> tuple[float, float]:
    """Horizontal speed (m/s) and yaw rate (rad/s) of an Odometry message's twist."""
    v = msg.twist.twist
    return math.hypot(float(v.linear.x), float(v.linear.y)), float(v.angular.z)
