"""``mammoth-ros2``: a thin ROS 2 node around the :class:`~mammoth.navigation.navigator.Navigator`.

    mammoth-ros2 CHECKPOINT_OR_EXPORT_DIR [--config default] [--set ros2.rate_hz=2 ...] [--topomap map.npz]

Subscribes to the configured topics (``ros2.topics``: rgb, thermal, lidar as ``sensor_msgs/Image`` /
``CompressedImage`` / ``PointCloud2``, odometry as ``nav_msgs/Odometry`` for the ego speed, and an optional
goal image), decodes them with the same functions as the bag reader (:mod:`mammoth.data.bags.decoders`),
steps the policy on a timer (``ros2.rate_hz``, paper: 2 Hz) and publishes the chosen trajectory as a
``nav_msgs/Path`` in ``ros2.frame_id``. A safe stop publishes a path whose poses all sit at the origin.

Everything except :func:`main` is plain Python (:class:`NodeLogic`) and tested with fake message objects;
``rclpy`` is imported only inside :func:`main`. Untested here (no ROS 2 on this machine): the rclpy
wiring in :func:`main` itself (subscription/publisher creation, QoS, the timer, clock conversion).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from mammoth.navigation.config import as_plain, load_navigation_config
from mammoth.navigation.navigator import Navigator, NavigatorOutput
from mammoth.navigation.replay import decode_sensor

log = logging.getLogger("mammoth.ros2")

#: message type names the node subscribes with, per modality
MSG_TYPES = {"rgb": "sensor_msgs/msg/Image", "thermal": "sensor_msgs/msg/Image", "lidar": "sensor_msgs/msg/PointCloud2",
             "odom": "nav_msgs/msg/Odometry", "goal": "sensor_msgs/msg/Image"}


def stamp_seconds(msg: Any) -> float:
    """Header stamp of a ROS message in seconds."""
    s = msg.header.stamp
    return int(s.sec) + int(getattr(s, "nanosec", getattr(s, "nsec", 0))) * 1e-9


@dataclass
class PathPose:
    x: float
    y: float
    yaw: float


@dataclass
class PathSpec:
    """What to publish: poses of the chosen trajectory in ``frame_id`` (robot frame) at ``stamp``."""

    frame_id: str
    stamp: float
    poses: list[PathPose]
    safe_stop: bool


def trajectory_poses(out: NavigatorOutput) -> list[PathPose]:
    """Waypoints of the chosen trajectory with the heading of each segment (the first from the origin)."""
    poses, px, py, yaw = [], 0.0, 0.0, 0.0
    for x, y in out.chosen.tolist():
        if math.hypot(x - px, y - py) > 1e-6:
            yaw = math.atan2(y - py, x - px)
        poses.append(PathPose(float(x), float(y), yaw))
        px, py = x, y
    return poses


class NodeLogic:
    """The node without ROS: message callbacks -> Navigator, timer -> :class:`PathSpec`.

    Args:
        navigator: the runtime.
        cfg: the navigation config (uses ``ros2``).
        planner: optional :class:`~mammoth.navigation.topomap.TopoPlanner` for topological navigation.
    """

    def __init__(self, navigator: Navigator, cfg: Any, planner: Any = None) -> None:
        self.nav, self.cfg = navigator, as_plain(cfg)
        rc = self.cfg["ros2"]
        self.topics: dict[str, str] = {k: v for k, v in rc["topics"].items() if v}
        self.frame_id = str(rc["frame_id"])
        self.planner = planner
        self.last: NavigatorOutput | None = None
        self.decode_errors = 0

    def modality_of(self, topic: str) -> str:
        for m, t in self.topics.items():
            if t == topic:
                return m
        raise KeyError(topic)

    def on_message(self, modality: str, msg: Any, msgtype: str | None = None) -> str:
        """Handle one message of ``modality`` (rgb, thermal, lidar, odom, goal); returns the verdict."""
        msgtype = msgtype or type(msg).__name__
        try:
            data = decode_sensor(modality, msgtype, msg)
        except Exception as err:  # noqa: BLE001 - a bad message must never take the node down
            self.decode_errors += 1
            log.warning("cannot decode %s message: %s", modality, err)
            return "decode-error"
        if modality == "goal":
            self.nav.set_goal(data)
            return "ok"
        return self.nav.observe("velocity" if modality == "odom" else modality, stamp_seconds(msg), data)

    def on_timer(self, now: float) -> PathSpec:
        """One policy step at ``now`` (s, the clock of the header stamps)."""
        if self.planner is not None:
            out, plan = self.nav.step_topological(now, self.planner)
            if plan is not None and plan.reached:
                log.info("final goal reached (node %d)", plan.closest)
        else:
            out = self.nav.step(now)
        self.last = out
        if out.safe_stop:
            log.warning("safe stop: %s", "; ".join(out.reasons))
        elif out.health.masked:
            log.info("masked: %s", out.health.summary())
        return PathSpec(self.frame_id, now, trajectory_poses(out), out.safe_stop)


def to_path_msg(spec: PathSpec, path_cls: Callable, pose_stamped_cls: Callable, make_stamp: Callable[[float], Any]) -> Any:
    """Build a ``nav_msgs/Path`` from ``spec`` with the given message classes (injected for testability)."""
    msg = path_cls()
    msg.header.frame_id = spec.frame_id
    msg.header.stamp = make_stamp(spec.stamp)
    for p in spec.poses:
        ps = pose_stamped_cls()
        ps.header.frame_id = spec.frame_id
        ps.header.stamp = make_stamp(spec.stamp)
        ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = p.x, p.y, 0.0
        ps.pose.orientation.z, ps.pose.orientation.w = math.sin(p.yaw / 2), math.cos(p.yaw / 2)
        msg.poses.append(ps)
    return msg


def build_logic(checkpoint: str, cfg: Any, topomap: str | None = None) -> NodeLogic:
    """Load a checkpoint (or an exported TorchScript folder) and wrap it in a :class:`NodeLogic`."""
    from pathlib import Path

    if Path(checkpoint).is_dir():
        from mammoth.navigation.export import TracedBackend

        policy: Any = TracedBackend.load(checkpoint)
    else:
        from mammoth.training.module import load_eval_policy

        policy = load_eval_policy(checkpoint)
    planner = None
    if topomap:
        from mammoth.navigation.topomap import TopoMap, TopoPlanner

        tc = as_plain(cfg)["topomap"]
        planner = TopoPlanner.from_config(TopoMap.load(topomap), tc)
    return NodeLogic(Navigator(policy, cfg), cfg, planner)


def main(argv: Sequence[str] | None = None) -> int:  # pragma: no cover - needs rclpy
    ap = argparse.ArgumentParser(prog="mammoth-ros2", description="MAMMOTH navigation node (ROS 2)")
    ap.add_argument("checkpoint")
    ap.add_argument("--config", default="default")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--topomap", default=None, help="topological map (.npz) to follow; exploration/goal topic without")
    args, ros_args = ap.parse_known_args(argv)
    try:
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry, Path
        from rclpy.node import Node
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import CompressedImage, Image, PointCloud2
    except ImportError as err:
        print(f"mammoth-ros2 needs a ROS 2 environment (rclpy): {err}", file=sys.stderr)
        return 2
    cfg = load_navigation_config(args.config, args.set)
    logic = build_logic(args.checkpoint, cfg, args.topomap)
    rc = as_plain(cfg)["ros2"]
    classes = {"rgb": Image, "thermal": Image, "goal": Image, "lidar": PointCloud2, "odom": Odometry}

    class MammothNode(Node):
        def __init__(self) -> None:
            super().__init__("mammoth")
            self.pub = self.create_publisher(Path, rc["path_topic"], 1)
            self.subs = []
            for modality, topic in logic.topics.items():
                cls = CompressedImage if topic.endswith("/compressed") else classes[modality]
                typename = f"sensor_msgs/msg/{cls.__name__}" if cls is not Odometry else "nav_msgs/msg/Odometry"
                self.subs.append(self.create_subscription(
                    cls, topic, lambda msg, m=modality, t=typename: logic.on_message(m, msg, t), qos_profile_sensor_data))
            self.timer = self.create_timer(1.0 / float(rc["rate_hz"]), self.tick)

        def tick(self) -> None:
            now = self.get_clock().now().nanoseconds * 1e-9
            spec = logic.on_timer(now)

            def make_stamp(t: float):
                return rclpy.time.Time(seconds=t).to_msg()

            self.pub.publish(to_path_msg(spec, Path, PoseStamped, make_stamp))

    rclpy.init(args=ros_args)
    node = MammothNode()
    try:
        rclpy.spin(node)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
