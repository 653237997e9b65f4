"""ROS 2 without ROS: a plan as a rosbag2 (MCAP storage), and recorded images from one.

Written and read with ``rosbags`` (pure Python, extra ``nlpplan[ros]``); no ROS install.

``write_plan_bag(folder, ...)`` (``ros2_bag/`` of a run), all in the frame ``map`` (the
scene's coordinates), poses camera-to-map (position the camera centre, orientation
``R^T`` of the world-to-camera ``R``; the camera frame is ROS's optical frame: z forward,
x right, y down, as nlpplan's), stamped with the trajectory's times from 0 [s]:

- ``/nlpplan/plan``, ``/nlpplan/straight``: ``nav_msgs/msg/Path`` (one message, stamp 0;
  each pose stamped at its camera's time);
- ``/nlpplan/cameras``: ``geometry_msgs/msg/PoseArray`` of the planned cameras;
- ``/nlpplan/map``: ``sensor_msgs/msg/PointCloud2`` of the map, fields ``x y z``
  (FLOAT64, map units), ``uncertainty`` (trace of the prior covariance, map units^2) and
  ``gain`` (the plan's trace(posterior cov) / trace(straight path's posterior cov): below 1
  where the plan does better), FLOAT64, little-endian;
- ``/nlpplan/camera_info``: ``sensor_msgs/msg/CameraInfo`` of each planned camera at its
  time (frame ``nlpplan_camera``; ``plumb_bob`` ``d = [k1, k2, p1, p2, 0]`` or, for
  ``opencv_fisheye``, ``equidistant`` ``[k1, k2, k3, k4]``), and ``/tf``
  (``tf2_msgs/msg/TFMessage``) ``map -> nlpplan_camera`` at the same times.

Recorded images for ``nlpplan replay --bag`` (``read_observation_bag``; a bag in that
layout is written by ``write_observation_bag``): per image, at one stamp,

- ``/nlpplan/camera_pose``: ``geometry_msgs/msg/PoseStamped``, camera-to-map, frame ``map``;
- ``/nlpplan/keypoints``: ``sensor_msgs/msg/PointCloud2``, ``header.frame_id`` the image's
  name, one point per keypoint with fields ``id`` (UINT32, the map point's track id), ``u``
  and ``v`` (FLOAT64, pixel [px]).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from nlpplan.app.plan_export import rotation_quaternion
from nlpplan.errors import ConfigError

__all__ = ["BAG_FOLDER", "TOPICS", "read_observation_bag", "write_observation_bag",
           "write_plan_bag"]

BAG_FOLDER = "ros2_bag"
MAP_FRAME = "map"
CAMERA_FRAME = "nlpplan_camera"
TOPICS = {"plan": "/nlpplan/plan", "straight": "/nlpplan/straight",
          "cameras": "/nlpplan/cameras", "map": "/nlpplan/map",
          "camera_info": "/nlpplan/camera_info", "tf": "/tf",
          "camera_pose": "/nlpplan/camera_pose", "keypoints": "/nlpplan/keypoints"}
FLOAT64, UINT32 = 8, 6  # sensor_msgs/msg/PointField datatypes


def _rosbags():
    from nlpplan.errors import require_extra

    require_extra("rosbags", "ros", "a ROS 2 bag (output.exports: ros2_bag, replay --bag)")
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    return Reader, Writer, StoragePlugin, get_typestore(Stores.ROS2_HUMBLE)


def available() -> bool:
    """Whether ``rosbags`` is installed (the default exports skip the bag without it)."""
    from nlpplan.errors import MissingExtraError

    try:
        _rosbags()
    except MissingExtraError:
        return False
    return True


class _Msgs:
    def __init__(self, ts):
        self.ts = ts
        self.T = ts.types

    def stamp(self, t: float):
        ns = int(round(float(t) * 1e9))
        return self.T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)

    def header(self, t: float, frame: str = MAP_FRAME):
        return self.T["std_msgs/msg/Header"](stamp=self.stamp(t), frame_id=frame)

    def pose(self, R, c):
        qw, qx, qy, qz = rotation_quaternion(np.asarray(R, float).T)  # camera-to-map
        G = "geometry_msgs/msg/"
        return self.T[G + "Pose"](position=self.T[G + "Point"](x=float(c[0]), y=float(c[1]),
                                                                z=float(c[2])),
                                  orientation=self.T[G + "Quaternion"](
                                      x=float(qx), y=float(qy), z=float(qz), w=float(qw)))

    def cloud(self, t: float, frame: str, columns: dict[str, np.ndarray]):
        names = list(columns)
        kinds = [UINT32 if columns[n].dtype == np.uint32 else FLOAT64 for n in names]
        dtype = np.dtype([(n, "<u4" if k == UINT32 else "<f8") for n, k in zip(
            names, kinds, strict=True)])
        n = len(next(iter(columns.values()))) if columns else 0
        rec = np.zeros(n, dtype=dtype)
        for name in names:
            rec[name] = columns[name]
        PF = self.T["sensor_msgs/msg/PointField"]
        fields = [PF(name=nm, offset=dtype.fields[nm][1], datatype=k, count=1)
                  for nm, k in zip(names, kinds, strict=True)]
        return self.T["sensor_msgs/msg/PointCloud2"](
            header=self.header(t, frame), height=1, width=n, fields=fields,
            is_bigendian=False, point_step=dtype.itemsize, row_step=dtype.itemsize * n,
            data=np.frombuffer(rec.tobytes(), dtype=np.uint8), is_dense=True)

    def camera_info(self, t: float, intr):
        model = getattr(intr, "model", "radial")
        if model == "opencv_fisheye":
            dist, d = "equidistant", [intr.k1, intr.k2, intr.k3, intr.k4]
        else:
            dist = "plumb_bob"
            d = [intr.k1, intr.k2, getattr(intr, "p1", 0.0), getattr(intr, "p2", 0.0), 0.0]
        K = np.array([[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1.0]])
        P = np.hstack([K, np.zeros((3, 1))])
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                          width=0, do_rectify=False)
        return self.T["sensor_msgs/msg/CameraInfo"](
            header=self.header(t, CAMERA_FRAME), height=int(intr.height),
            width=int(intr.width), distortion_model=dist, d=np.array(d, float),
            k=K.reshape(-1), r=np.eye(3).reshape(-1), p=P.reshape(-1), binning_x=0,
            binning_y=0, roi=roi)

    def tf(self, t: float, R, c):
        G = "geometry_msgs/msg/"
        p = self.pose(R, c)
        tr = self.T[G + "Transform"](translation=self.T[G + "Vector3"](
            x=p.position.x, y=p.position.y, z=p.position.z), rotation=p.orientation)
        ts = self.T[G + "TransformStamped"](header=self.header(t), child_frame_id=CAMERA_FRAME,
                                            transform=tr)
        return self.T["tf2_msgs/msg/TFMessage"](transforms=[ts])


def _new_folder(folder: Path) -> Path:
    if folder.exists():
        raise ConfigError(f"{folder}: a ROS 2 bag is written into a new folder; it exists")
    return folder


class _BagWriter:
    def __init__(self, folder: Path):
        _, Writer, StoragePlugin, ts = _rosbags()
        self.m = _Msgs(ts)
        self.w = Writer(_new_folder(Path(folder)), version=8,
                        storage_plugin=StoragePlugin.MCAP)
        self.conns: dict[str, object] = {}

    def __enter__(self):
        self.w.open()
        return self

    def __exit__(self, *exc):
        self.w.close()

    def write(self, topic: str, t: float, msg) -> None:
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msg.__msgtype__,
                                                      typestore=self.m.ts)
        self.w.write(self.conns[topic], int(round(t * 1e9)),
                     self.m.ts.serialize_cdr(msg, msg.__msgtype__))


def write_plan_bag(folder: str | os.PathLike, intrinsics, plan: dict, straight: dict,
                   points, uncertainty, gain) -> str:
    """Write the plan's bag (see the module notes) into the new folder ``folder``.

    ``plan``, ``straight``: ``path`` (M, 3) [map units], ``rotations`` (M, 3, 3,
    world-to-camera), ``times`` (M,) [s]; ``points`` (N, 3), ``uncertainty`` and ``gain``
    (N,). Returns the folder's name."""
    folder = Path(folder)
    with _BagWriter(folder) as b:
        m = b.m
        for key in ("plan", "straight"):
            P, R, T = (np.asarray(plan[k] if key == "plan" else straight[k], float)
                       for k in ("path", "rotations", "times"))
            poses = [m.T["geometry_msgs/msg/PoseStamped"](header=m.header(t), pose=m.pose(r, c))
                     for r, c, t in zip(R, P, T, strict=True)]
            b.write(TOPICS[key], 0.0, m.T["nav_msgs/msg/Path"](header=m.header(0.0),
                                                               poses=poses))
        P, R, T = (np.asarray(plan[k], float) for k in ("path", "rotations", "times"))
        b.write(TOPICS["cameras"], 0.0, m.T["geometry_msgs/msg/PoseArray"](
            header=m.header(0.0), poses=[m.pose(r, c) for r, c in zip(R, P, strict=True)]))
        X = np.asarray(points, float).reshape(-1, 3)
        b.write(TOPICS["map"], 0.0, m.cloud(0.0, MAP_FRAME, {
            "x": X[:, 0], "y": X[:, 1], "z": X[:, 2],
            "uncertainty": np.asarray(uncertainty, float), "gain": np.asarray(gain, float)}))
        for r, c, t in zip(R, P, T, strict=True):
            b.write(TOPICS["camera_info"], float(t), m.camera_info(float(t), intrinsics))
            b.write(TOPICS["tf"], float(t), m.tf(float(t), r, c))
    return folder.name


def write_observation_bag(folder: str | os.PathLike, names, rotations, centres, keypoints,
                          times=None) -> Path:
    """A bag of recorded images in the layout ``read_observation_bag`` reads: ``names``
    (image names), ``rotations`` (M, 3, 3, world-to-camera), ``centres`` (M, 3),
    ``keypoints`` (M mappings point id -> (u, v) [px]), ``times`` (M,) [s] (default 0, 1,
    ...)."""
    folder = Path(folder)
    M = len(names)
    T = np.arange(M, dtype=float) if times is None else np.asarray(times, float)
    with _BagWriter(folder) as b:
        m = b.m
        for k in range(M):
            t = float(T[k])
            b.write(TOPICS["camera_pose"], t, m.T["geometry_msgs/msg/PoseStamped"](
                header=m.header(t), pose=m.pose(rotations[k], centres[k])))
            ids = np.array(sorted(keypoints[k]), dtype=np.uint32)
            uv = np.array([keypoints[k][int(i)] for i in ids], float).reshape(-1, 2)
            b.write(TOPICS["keypoints"], t, m.cloud(t, str(names[k]),
                                                    {"id": ids, "u": uv[:, 0], "v": uv[:, 1]}))
    return folder


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)


def cloud_columns(msg) -> dict[str, np.ndarray]:
    """The fields of a ``PointCloud2`` (one row, little-endian UINT32 / FLOAT32 / FLOAT64
    fields) as arrays."""
    kinds = {UINT32: "u4", 7: "f4", FLOAT64: "f8"}
    if msg.is_bigendian:
        raise ConfigError("keypoints: big-endian PointCloud2 is not read")
    try:
        dtype = np.dtype({"names": [f.name for f in msg.fields],
                          "formats": ["<" + kinds[f.datatype] for f in msg.fields],
                          "offsets": [f.offset for f in msg.fields],
                          "itemsize": msg.point_step})
    except KeyError:
        raise ConfigError("keypoints: PointCloud2 fields must be UINT32, FLOAT32 or FLOAT64, "
                          f"got {[(f.name, f.datatype) for f in msg.fields]}") from None
    rec = np.frombuffer(np.asarray(msg.data, np.uint8).tobytes(), dtype=dtype,
                        count=msg.width * msg.height)
    return {n: np.array(rec[n]) for n in dtype.names}


def read_observation_bag(folder: str | os.PathLike) -> list[tuple]:
    """``[(name, R, centre, keypoints), ...]`` of the images of a bag in the layout of the
    module notes, in stamp order: ``R`` world-to-camera, ``keypoints`` point id -> (u, v)
    [px]. Refused (``ConfigError``) when a topic is missing or a stamp has no partner."""
    from nlpplan.scenes.colmap import quaternion_rotation

    Reader, _, _, ts = _rosbags()
    folder = Path(folder)
    if not (folder / "metadata.yaml").is_file():
        raise ConfigError(f"--bag: {folder} is not a rosbag2 folder (no metadata.yaml)")
    poses, kps = {}, {}
    with Reader(folder) as r:
        topics = {c.topic for c in r.connections}
        need = [TOPICS["camera_pose"], TOPICS["keypoints"]]
        if not all(t in topics for t in need):
            raise ConfigError(f"--bag: {folder} needs the topics {need} (found "
                              f"{sorted(topics)})")
        conns = [c for c in r.connections if c.topic in need]
        for conn, _, raw in r.messages(connections=conns):
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == TOPICS["camera_pose"]:
                o, p = msg.pose.orientation, msg.pose.position
                Rcw = quaternion_rotation(np.array([o.w, o.x, o.y, o.z]))
                poses[_stamp_ns(msg.header)] = (Rcw.T, np.array([p.x, p.y, p.z]))
            else:
                cols = cloud_columns(msg)
                if not {"id", "u", "v"} <= set(cols):
                    raise ConfigError("--bag: keypoints need the fields id, u, v, got "
                                      f"{sorted(cols)}")
                kps[_stamp_ns(msg.header)] = (msg.header.frame_id, {
                    int(i): np.array([u, v]) for i, u, v in zip(cols["id"], cols["u"],
                                                                cols["v"], strict=True)})
    unpaired = sorted(set(poses) ^ set(kps))
    if unpaired:
        raise ConfigError(f"--bag: {len(unpaired)} stamps have a camera pose or keypoints but "
                          f"not both (first {unpaired[0]} ns)")
    return [(kps[s][0], poses[s][0], poses[s][1], kps[s][1]) for s in sorted(poses)]


def replay_bag(cfg, bag, out_dir, replay_session, log=None, force: bool = False) -> dict:
    """``nlpplan replay --bag``: the images of ``bag`` (``read_observation_bag``) through
    the config's session (``replay.replay_session``; the camera is ``cfg.camera``), written
    to ``out_dir`` like a model's replay; ``replay.final`` describes the map (no model to
    compare with: ``n_points``, ``n_dropped``, ``reprojection_rms_session``)."""
    import json
    import time

    from nlpplan.app.output import atomic_dir, json_safe
    from nlpplan.loop.session_map import reprojection_rms
    from nlpplan.model.information import matrix_from_sym3

    frames = read_observation_bag(bag)
    if not frames:
        raise ConfigError(f"--bag: {bag} holds no images")
    with atomic_dir(Path(out_dir), force=force, kind="replay") as tmp:
        t0 = time.perf_counter()
        session, steps = replay_session(cfg, None, None, log, frames=frames)
        m = session.map
        final = {"n_points": int(m.ids.size), "n_images": len(frames),
                 "n_dropped": len(m.dropped),
                 "reprojection_rms_session": reprojection_rms(m, m.points, m.ids)
                 if m.ids.size else None}
        result = {"name": cfg.name, "replay": {
            "source": {"bag": str(bag)}, "steps": steps, "final": final,
            "total_s": time.perf_counter() - t0, "warm_up": session.planners.warmed,
            "builds": [{"bucket": b, "n_free": k, "compile_s": s}
                       for b, k, s in session.builds]}, "config": cfg.to_dict()}
        np.savez(tmp / "replay_map.npz", point_ids=m.ids, points=m.points,
                 prior=matrix_from_sym3(m.prior))
        with open(tmp / "result.json", "w") as f:
            json.dump(json_safe(result), f, indent=2, allow_nan=False)
    return result
