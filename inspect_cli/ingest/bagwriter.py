"""Writing recordings: sensor messages built from numpy and written as a ROS 1 bag or a ROS 2 bag (MCAP, sqlite3).

The counterpart of ingest/messages.py, used by ``export-bag`` and by tests that need a recording with
particular content (two stations, a broken topic). Messages are written in receive-time order.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ..errors import ParameterError

FORMATS = ("mcap", "ros1", "sqlite3")
"""``mcap``: a ROS 2 bag folder with MCAP storage; ``sqlite3``: the same with .db3; ``ros1``: one .bag file."""

# sensor_msgs/PointField datatypes by numpy dtype.
_FIELD_CODE = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}


class BagWriter:
    """A recording being written (context manager); ``path`` must not exist."""

    def __init__(self, path: str | os.PathLike, fmt: str = "mcap"):
        if fmt not in FORMATS:
            raise ParameterError(f"recording format '{fmt}' is not one of {', '.join(FORMATS)}")
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        self.fmt = fmt
        self.ros1 = fmt == "ros1"
        self.store = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        self.T = self.store.types
        self._conns: dict[str, object] = {}
        self._seq: dict[str, int] = {}
        self._writer = None

    def __enter__(self) -> BagWriter:
        if self.ros1:
            from rosbags.rosbag1 import Writer

            self._writer = Writer(self.path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if self.fmt == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        self._writer.open()
        return self

    def __exit__(self, *exc) -> None:
        self._writer.close()

    def write(self, topic: str, t_log_ns: int, msg) -> None:
        """Write one message at receive time ``t_log_ns``."""
        typ = msg.__msgtype__
        con = self._conns.get(topic)
        if con is None:
            con = self._writer.add_connection(topic, typ, typestore=self.store)
            self._conns[topic] = con
        data = self.store.serialize_ros1(msg, typ) if self.ros1 else self.store.serialize_cdr(msg, typ)
        self._writer.write(con, int(t_log_ns), data)

    # Messages -----------------------------------------------------------------------------------

    def header(self, stamp_ns: int, frame_id: str, topic: str = ""):
        t = self.T["builtin_interfaces/msg/Time"](
            sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)
        )
        H = self.T["std_msgs/msg/Header"]
        if self.ros1:
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            return H(seq=seq, stamp=t, frame_id=frame_id)
        return H(stamp=t, frame_id=frame_id)

    def compressed_image(self, stamp_ns: int, data: bytes, fmt: str, frame_id: str, topic: str = ""):
        """CompressedImage holding ``data`` (PNG or JPEG bytes) as they are."""
        return self.T["sensor_msgs/msg/CompressedImage"](
            header=self.header(stamp_ns, frame_id, topic),
            format=fmt,
            data=np.frombuffer(data, np.uint8).copy(),
        )

    def image(
        self, stamp_ns: int, img: np.ndarray, encoding: str, frame_id: str, topic: str = "", pad_px: int = 0
    ):
        """Image from a ``(H, W)`` or ``(H, W, C)`` array; ``pad_px`` pads each row (a step larger than the pixels)."""
        a = np.ascontiguousarray(img)
        h, w = a.shape[:2]
        row = a.reshape(h, -1).view(np.uint8)
        step = row.shape[1] + pad_px * a.dtype.itemsize
        buf = np.zeros((h, step), np.uint8)
        buf[:, : row.shape[1]] = row
        return self.T["sensor_msgs/msg/Image"](
            header=self.header(stamp_ns, frame_id, topic),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=step,
            data=buf.ravel(),
        )

    def cloud(self, stamp_ns: int, points: np.ndarray, frame_id: str, topic: str = ""):
        """PointCloud2 of one structured array ``(N,)``: its fields, offsets and itemsize as they are."""
        dt = points.dtype
        fields = []
        for name in dt.names:
            base, off = dt.fields[name][0], dt.fields[name][1]
            code = _FIELD_CODE[base.str.lstrip("<>|=")]
            fields.append(self.T["sensor_msgs/msg/PointField"](name=name, offset=off, datatype=code, count=1))
        n = len(points)
        return self.T["sensor_msgs/msg/PointCloud2"](
            header=self.header(stamp_ns, frame_id, topic),
            height=1,
            width=n,
            fields=fields,
            is_bigendian=False,
            point_step=dt.itemsize,
            row_step=dt.itemsize * n,
            data=np.frombuffer(points.tobytes(), np.uint8).copy(),
            is_dense=False,
        )

    def joint_state(self, stamp_ns: int, names: list[str], positions_rad, topic: str = ""):
        p = np.asarray(positions_rad, np.float64)
        return self.T["sensor_msgs/msg/JointState"](
            header=self.header(stamp_ns, "", topic),
            name=list(names),
            position=p.copy(),
            velocity=np.zeros(0),
            effort=np.zeros(0),
        )

    def navsat_fix(
        self,
        stamp_ns: int,
        lat_deg: float,
        lon_deg: float,
        height_m: float,
        status: int,
        cov_enu_m2,
        topic: str = "",
    ):
        cov = np.asarray(cov_enu_m2, np.float64).reshape(9)
        known = bool(np.all(np.isfinite(cov)))
        St = self.T["sensor_msgs/msg/NavSatStatus"]
        return self.T["sensor_msgs/msg/NavSatFix"](
            header=self.header(stamp_ns, "gnss", topic),
            status=St(status=int(status), service=1),
            latitude=float(lat_deg),
            longitude=float(lon_deg),
            altitude=float(height_m),
            position_covariance=cov if known else np.zeros(9),
            # KNOWN (3) when the full matrix is there, UNKNOWN (0) otherwise.
            position_covariance_type=3 if known else 0,
        )

    def imu_heading(self, stamp_ns: int, yaw_enu_rad: float, var_rad2: float, topic: str = ""):
        """Imu with only an orientation: a rotation of ``yaw_enu_rad`` about up (ENU, REP 103)."""
        V = self.T["geometry_msgs/msg/Vector3"]
        Q = self.T["geometry_msgs/msg/Quaternion"]
        cov = np.zeros(9)
        if math.isfinite(var_rad2):
            cov[[0, 4, 8]] = [1e-6, 1e-6, var_rad2]
        no = np.zeros(9)
        no[0] = -1.0  # REP 145: "no angular velocity / acceleration"
        return self.T["sensor_msgs/msg/Imu"](
            header=self.header(stamp_ns, "gnss", topic),
            orientation=Q(x=0.0, y=0.0, z=math.sin(yaw_enu_rad / 2), w=math.cos(yaw_enu_rad / 2)),
            orientation_covariance=cov,
            angular_velocity=V(x=0.0, y=0.0, z=0.0),
            angular_velocity_covariance=no.copy(),
            linear_acceleration=V(x=0.0, y=0.0, z=0.0),
            linear_acceleration_covariance=no.copy(),
        )

    def odometry(self, stamp_ns: int, speed_mps: float, yaw_rate_rad_s: float, topic: str = ""):
        T = self.T
        V = T["geometry_msgs/msg/Vector3"]
        pose = T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            covariance=np.zeros(36),
        )
        twist = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                linear=V(x=float(speed_mps), y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=float(yaw_rate_rad_s))
            ),
            covariance=np.zeros(36),
        )
        return T["nav_msgs/msg/Odometry"](
            header=self.header(stamp_ns, "odom", topic), child_frame_id="base_link", pose=pose, twist=twist
        )


def cloud_points(cols: dict[str, np.ndarray]) -> np.ndarray:
    """PCD columns as the points a Velodyne-style driver publishes: x y z (float32), 4 bytes of padding,
    intensity (float32), ring (uint16 when every ring is a small integer, else float32), 32 bytes a point."""
    ring = cols.get("ring")
    ring_int = (
        ring is not None
        and np.all(np.isfinite(ring))
        and np.all(ring == np.round(ring))
        and (ring.size == 0 or (ring.min() >= 0 and ring.max() <= 65535))
    )
    names, formats, offsets = ["x", "y", "z"], ["<f4"] * 3, [0, 4, 8]
    if "intensity" in cols:
        names.append("intensity")
        formats.append("<f4")
        offsets.append(16)
    if ring is not None:
        names.append("ring")
        formats.append("<u2" if ring_int else "<f4")
        offsets.append(20)
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": 32})
    n = len(cols["x"])
    out = np.zeros(n, dtype=dt)
    for k in names:
        out[k] = cols[k]
    return out
