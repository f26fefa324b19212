"""Topological memory (NoMaD-style): a chain of goal images from a recorded run, localised by the distance head.

A :class:`TopoMap` holds node images (and poses where known) in driving order; the last node is the goal.
:class:`TopoPlanner` keeps the last localised node and, every step,

1. offers the window ``[last - radius, last + radius]`` of candidate nodes (:meth:`TopoPlanner.candidates`);
2. takes the predicted temporal distance to each (one batched forward: ``Navigator.goal_distances``);
3. localises and picks the subgoal: the localised node, or the next one once it is within
   ``close_threshold`` (:meth:`TopoPlanner.update`);
4. reports the goal reached when the localised node is the last one and within the threshold.

Localisation is NoMaD's by default (``localiser: argmin``: the node of smallest predicted distance, afresh every
step). ``localiser: filter`` keeps a belief over the nodes instead (:class:`NodeFilter`, a discrete Bayes
filter): one noisy prediction can no longer throw the robot ten nodes back and forth between steps, but a
robot more than ``radius`` nodes from the belief's mode is not found again (the window follows the mode), so on
12 validation routes it reached fewer goals than argmin (report/cpu/localiser/) and is not the default.

Maps can be built from a bag (:meth:`TopoMap.from_bag`: one RGB frame every ``spacing_s``, pose from the
odometry when the bag has it), from a simulator route (:meth:`TopoMap.from_route`) and saved as ``.npz``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class TopoMap:
    """Node images ``[N, H, W, 3]`` uint8 (driving order, last = goal) and optional poses ``[N, 3]`` x, y, yaw."""

    images: np.ndarray
    poses: np.ndarray | None = None
    stamps: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.images = np.asarray(self.images)
        if self.images.ndim != 4 or self.images.shape[-1] != 3 or self.images.dtype != np.uint8 or len(self.images) < 1:
            raise ValueError(f"topomap images must be [N, H, W, 3] uint8 with N >= 1, got {self.images.shape} {self.images.dtype}")
        if self.poses is not None and len(self.poses) != len(self.images):
            raise ValueError(f"topomap has {len(self.images)} images but {len(self.poses)} poses")

    def __len__(self) -> int:
        return len(self.images)

    @property
    def goal_index(self) -> int:
        return len(self.images) - 1

    def save(self, path: str | Path) -> None:
        """Write an ``.npz`` (images, poses and stamps when known)."""
        extra = {k: v for k, v in (("poses", self.poses), ("stamps", self.stamps)) if v is not None}
        np.savez_compressed(path, images=self.images, **extra)

    @classmethod
    def load(cls, path: str | Path) -> TopoMap:
        z = np.load(path, allow_pickle=False)
        return cls(z["images"], z["poses"] if "poses" in z else None, z["stamps"] if "stamps" in z else None)

    @classmethod
    def from_route(cls, route: Any) -> TopoMap:
        """From a simulator :class:`mammoth.sim.env.Route` (its nodes are already spaced along the path)."""
        return cls(np.asarray(route.rgb), np.asarray(route.poses, dtype=np.float64))

    @classmethod
    def from_bag(cls, bag: str | Path, source: Any = "sim", spacing_s: float = 1.0, image_size: int | None = 96) -> TopoMap:
        """One RGB frame every ``spacing_s`` seconds of a recorded run (poses from its odometry if present)."""
        from mammoth.data.bags import decoders as dec
        from mammoth.data.bags.reader import iter_raw, open_bag
        from mammoth.data.preprocess import resize_frame
        from mammoth.data.sources import load_source

        src = load_source(source)
        rgb_topic, odom_topic = src.topic("rgb"), src.topic("odom")
        if rgb_topic is None:
            raise ValueError(f"source {src.name!r} names no rgb topic; a topological map needs images")
        images, stamps, odom_t, odom_p = [], [], [], []
        last = -np.inf
        with open_bag(Path(bag)) as reader:
            for topic, msgtype, t, raw in iter_raw(reader, Path(bag), [x for x in (rgb_topic, odom_topic) if x]):
                msg = reader.deserialize(raw, msgtype)
                stamp = (dec.stamp_ns(msg) or t) * 1e-9
                if topic == odom_topic:
                    o = dec.decode_odometry(msg)
                    odom_t.append(stamp)
                    odom_p.append((o[0], o[1], float(dec.quaternion_yaw(o[3:7]))))
                elif stamp - last >= spacing_s:
                    img = dec.decode_compressed_image(msg) if msgtype.endswith("CompressedImage") else dec.decode_image(msg)
                    if img.ndim == 2:
                        img = np.repeat(img[:, :, None], 3, axis=2).astype(np.uint8)
                    images.append(resize_frame(img, image_size) if image_size else img)
                    stamps.append(stamp)
                    last = stamp
        if not images:
            raise ValueError(f"{bag}: no images on {rgb_topic}")
        poses = None
        if odom_t:
            ot, op = np.asarray(odom_t), np.asarray(odom_p)
            idx = np.clip(np.searchsorted(ot, stamps), 0, len(ot) - 1)
            poses = op[idx]
        return cls(np.stack(images), poses, np.asarray(stamps))


class NodeFilter:
    """A discrete Bayes filter over the map's nodes, fed with predicted temporal distances.

    Each step the belief moves by the motion prior (``stay`` / one node ``forward`` / one node ``back``, then a
    ``uniform`` share spread over all nodes, so that a node the evidence favours can win from near-zero belief),
    then is weighted by the likelihood ``exp(-d / temperature)`` of each node of the window; nodes outside the
    window get the window's worst likelihood (it carries no evidence about them), so only a robot inside the
    window is found again. The localised node is the belief's mode.
    """

    def __init__(self, n_nodes: int, start: int = 0, stay: float = 0.70, forward: float = 0.25, back: float = 0.05,
                 uniform: float = 0.01, temperature: float = 3.0) -> None:
        probs = {"stay": stay, "forward": forward, "back": back}
        if any(v < 0 for v in probs.values()) or not np.isclose(sum(probs.values()), 1.0):
            raise ValueError(f"topomap.filter stay/forward/back must be >= 0 and sum to 1, got {probs}")
        if not 0.0 <= uniform < 1.0:
            raise ValueError(f"topomap.filter.uniform must be in [0, 1), got {uniform}")
        if temperature <= 0:
            raise ValueError(f"topomap.filter.temperature must be > 0, got {temperature}")
        if not 0 <= start < n_nodes:
            raise ValueError(f"start node {start} outside a map of {n_nodes} nodes")
        self.stay, self.forward, self.back = float(stay), float(forward), float(back)
        self.uniform, self.temperature = float(uniform), float(temperature)
        self.belief = np.zeros(n_nodes)
        self.belief[start] = 1.0

    def predict(self) -> None:
        """Apply the motion prior (mass pushed past either end of the map stays on the end node)."""
        b = self.belief
        moved = self.stay * b
        moved[1:] += self.forward * b[:-1]
        moved[-1] += self.forward * b[-1]
        moved[:-1] += self.back * b[1:]
        moved[0] += self.back * b[0]
        self.belief = (1.0 - self.uniform) * moved + self.uniform / len(b)

    def update(self, window: Sequence[int], distances: np.ndarray) -> int:
        """Weigh the predicted belief by the window's ``distances`` (inf = no evidence) and return the mode."""
        self.predict()
        d = np.asarray(distances, dtype=np.float64)
        finite = np.isfinite(d)
        if finite.any():
            worst = d[finite].max()
            log_lik = np.full(len(self.belief), -worst / self.temperature)
            idx = np.asarray(window)[finite]
            log_lik[idx] = -d[finite] / self.temperature
            post = self.belief * np.exp(log_lik - log_lik.max())
            self.belief = post / post.sum()
        return int(np.argmax(self.belief))


@dataclass
class PlanStep:
    """One localisation + subgoal decision."""

    closest: int
    subgoal: int
    reached: bool
    window: list[int]
    distances: np.ndarray


class TopoPlanner:
    """Follows a :class:`TopoMap` with a distance predictor (NoMaD defaults: radius 4, close threshold 3).

    Args:
        topomap: the map to follow.
        radius: nodes either side of the last localisation that are compared.
        close_threshold: predicted distance under which a node counts as reached.
        start: node where the robot starts (0: the start of the recorded run).
        node_filter: localise with this :class:`NodeFilter` instead of NoMaD's per-step argmin.
    """

    def __init__(self, topomap: TopoMap, radius: int = 4, close_threshold: float = 3.0, start: int = 0,
                 id_offset: int = 1_000_000, node_filter: NodeFilter | None = None) -> None:
        if radius < 0:
            raise ValueError(f"topomap.radius must be >= 0, got {radius}")
        self.topomap = topomap
        self.radius, self.close_threshold = int(radius), float(close_threshold)
        self.closest = int(start)
        self.reached = False
        self.id_offset = id_offset  # goal ids for the Navigator's goal-token cache, disjoint from its own ids
        self.node_filter = node_filter

    @classmethod
    def from_config(cls, topomap: TopoMap, cfg: Mapping[str, Any], start: int = 0) -> TopoPlanner:
        """From the navigation config's ``topomap`` section (radius, close_threshold, localiser, filter)."""
        localiser = str(cfg.get("localiser", "argmin"))
        if localiser not in ("argmin", "filter"):
            raise ValueError(f"topomap.localiser={localiser!r}: expected argmin (NoMaD) or filter")
        node_filter = None
        if localiser == "filter":
            node_filter = NodeFilter(len(topomap), start, **{k: float(v) for k, v in cfg["filter"].items()})
        return cls(topomap, int(cfg["radius"]), float(cfg["close_threshold"]), start, node_filter=node_filter)

    def node_id(self, index: int) -> int:
        return self.id_offset + int(index)

    def candidates(self) -> list[int]:
        """Node indices to compare this step."""
        lo = max(self.closest - self.radius, 0)
        hi = min(self.closest + self.radius, self.topomap.goal_index)
        return list(range(lo, hi + 1))

    def update(self, distances: Sequence[float], window: Sequence[int] | None = None) -> PlanStep:
        """Localise with the predicted ``distances`` to :meth:`candidates` and choose the subgoal."""
        window = list(window) if window is not None else self.candidates()
        d = np.asarray(distances, dtype=np.float64)
        if d.shape != (len(window),):
            raise ValueError(f"expected {len(window)} distances for window {window}, got shape {d.shape}")
        d = np.where(np.isfinite(d), d, np.inf)  # a non-finite prediction never wins the localisation
        if self.node_filter is None:
            self.closest = window[int(np.argmin(d))]
        else:
            self.closest = self.node_filter.update(window, d)
        if self.closest in window:
            j = window.index(self.closest)
            close = bool(d[j] < self.close_threshold)
            sub = window[min(j + 1, len(window) - 1)] if close else self.closest
        else:  # the filter's mode left the window (no prediction for it): head for it, the window follows
            close, sub = False, self.closest
        self.reached = self.reached or (close and self.closest == self.topomap.goal_index)
        return PlanStep(self.closest, sub, self.reached, window, d)

    def step(self, distance_fn) -> PlanStep:
        """``distance_fn(window) -> distances``; convenience for callers without a Navigator."""
        window = self.candidates()
        return self.update(distance_fn(window), window)
