"""Drawing helpers: candidate trajectories projected onto the camera image (paper Fig. 2), a bird's-eye
inset, a text panel with the step's predicted cost and distance, and image strips.

Frames: trajectories are in the vehicle frame (x forward, y left, z up, metres, on the ground z = 0); the
pinhole camera sits at ``position`` in that frame, looks forward, pitched down by ``pitch_deg`` and turned
left by ``yaw_deg``. Camera axes follow OpenCV (x right, y down, z along the optical axis).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

#: BGR-free RGB colours (images here are RGB)
CANDIDATE_RGB = (0, 200, 255)  # light blue: the sampled candidates
CHOSEN_RGB = (255, 40, 200)  # magenta: the chosen trajectory
STOP_RGB = (255, 40, 40)


@dataclass
class PinholeCamera:
    """A pinhole camera in the vehicle frame (intrinsics in pixels for a ``width`` x ``height`` image)."""

    width: int = 640
    height: int = 480
    fx: float = 320.0
    fy: float = 320.0
    cx: float = 320.0
    cy: float = 240.0
    position: tuple[float, float, float] = (0.0, 0.0, 1.0)
    pitch_deg: float = 10.0
    yaw_deg: float = 0.0

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> PinholeCamera:
        c = dict(cfg)
        c["position"] = tuple(float(v) for v in c.get("position", (0.0, 0.0, 1.0)))
        return cls(**c)

    def scaled(self, width: int, height: int) -> PinholeCamera:
        """The same camera for an image of another size (intrinsics scale with the resolution)."""
        sx, sy = width / self.width, height / self.height
        return PinholeCamera(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy,
                             self.position, self.pitch_deg, self.yaw_deg)

    def rotation(self) -> np.ndarray:
        """Rows: camera x, y, z axes expressed in the vehicle frame."""
        p, y = math.radians(self.pitch_deg), math.radians(self.yaw_deg)
        fwd = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), -math.sin(p)])
        right = np.array([math.sin(y), -math.cos(y), 0.0])
        down = np.cross(fwd, right)
        return np.stack([right, down, fwd])

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vehicle-frame points ``[N, 3]`` -> pixels ``[N, 2]`` and whether each is in front of the camera."""
        cam = (np.asarray(points, dtype=np.float64) - np.asarray(self.position)) @ self.rotation().T
        z = cam[:, 2]
        valid = z > 0.05
        zs = np.where(valid, z, 1.0)
        uv = np.stack([self.fx * cam[:, 0] / zs + self.cx, self.fy * cam[:, 1] / zs + self.cy], axis=1)
        return uv, valid


def _ground(traj: np.ndarray) -> np.ndarray:
    """``[T, 2]`` waypoints -> ``[T+1, 3]`` ground points starting at the robot."""
    pts = np.concatenate([np.zeros((1, 2)), np.asarray(traj, dtype=np.float64)], axis=0)
    return np.concatenate([pts, np.zeros((len(pts), 1))], axis=1)


def _cost_rgb(c: float) -> tuple[int, int, int]:
    c = float(np.clip(c, 0.0, 1.0))
    return int(255 * c), int(255 * (1 - c)), 0


def draw_trajectories(
    image: np.ndarray,
    trajectories: np.ndarray,
    chosen_index: int,
    camera: PinholeCamera,
    costs: np.ndarray | None = None,
    safe_stop: bool = False,
) -> np.ndarray:
    """Draw every candidate (thin, one colour) and the chosen one (thick, another; waypoints coloured by
    predicted cost, green = 0 to red = 1) onto a copy of the RGB ``image``."""
    out = np.ascontiguousarray(image.copy())
    cam = camera.scaled(out.shape[1], out.shape[0])
    scale = max(1, out.shape[0] // 240)
    order = [i for i in range(len(trajectories)) if i != chosen_index] + [chosen_index]
    for i in order:
        uv, valid = cam.project(_ground(trajectories[i]))
        chosen = i == chosen_index
        pts = uv[valid].round().astype(np.int32).reshape(-1, 1, 2)
        if len(pts) >= 2:
            colour = STOP_RGB if safe_stop else (CHOSEN_RGB if chosen else CANDIDATE_RGB)
            cv2.polylines(out, [pts], False, colour, (3 if chosen else 1) * scale, cv2.LINE_AA)
        if chosen:
            for j, (q, ok) in enumerate(zip(uv[1:], valid[1:])):
                if ok:
                    c = costs[i, j] if costs is not None else 0.0
                    cv2.circle(out, (int(round(q[0])), int(round(q[1]))), 3 * scale, _cost_rgb(c), -1, cv2.LINE_AA)
    return out


def draw_bev(trajectories: np.ndarray, chosen_index: int, size: int = 160, metres: float = 5.0,
             safe_stop: bool = False) -> np.ndarray:
    """Bird's-eye inset ``[size, size, 3]``: robot at the bottom centre, x up, y left, ``metres`` to the top."""
    bev = np.full((size, size, 3), 30, np.uint8)
    px = (size - 10) / metres

    def to_px(traj: np.ndarray) -> np.ndarray:
        t = _ground(traj)[:, :2]
        return np.stack([size / 2 - t[:, 1] * px, size - 5 - t[:, 0] * px], 1).round().astype(np.int32)

    for r in range(1, int(metres) + 1):  # range rings every metre
        cv2.circle(bev, (size // 2, size - 5), int(r * px), (70, 70, 70), 1)
    order = [i for i in range(len(trajectories)) if i != chosen_index] + [chosen_index]
    for i in order:
        chosen = i == chosen_index
        colour = STOP_RGB if safe_stop else (CHOSEN_RGB if chosen else CANDIDATE_RGB)
        cv2.polylines(bev, [to_px(trajectories[i]).reshape(-1, 1, 2)], False, colour, 2 if chosen else 1, cv2.LINE_AA)
    cv2.drawMarker(bev, (size // 2, size - 5), (255, 255, 255), cv2.MARKER_TRIANGLE_UP, 8, 2)
    return bev


def draw_panel(image: np.ndarray, lines: Sequence[str], bev: np.ndarray | None = None) -> np.ndarray:
    """Put text lines (top left, on a dark box) and the optional bird's-eye inset (top right) on ``image``."""
    out = np.ascontiguousarray(image.copy())
    h, w = out.shape[:2]
    fs = max(0.4, h / 900)
    lh = int(22 * fs / 0.6)
    box_h = lh * len(lines) + 8
    box_w = min(w, int(max((len(s) for s in lines), default=0) * 11 * fs / 0.6) + 10)
    out[:box_h, :box_w] = (out[:box_h, :box_w] * 0.35).astype(np.uint8)
    for i, s in enumerate(lines):
        cv2.putText(out, s, (5, lh * (i + 1)), cv2.FONT_HERSHEY_SIMPLEX, fs, (255, 255, 255), 1, cv2.LINE_AA)
    if bev is not None:
        side = min(bev.shape[0], h // 2, w // 3)
        inset = cv2.resize(bev, (side, side), interpolation=cv2.INTER_AREA)
        out[:side, w - side:] = inset
    return out


def step_lines(step: int, stamp: float, out: Any) -> list[str]:
    """Text for one :class:`~mammoth.navigation.navigator.NavigatorOutput`."""
    mask = " ".join(f"{m}:{'on' if k else 'off'}" for m, k in out.mask.items())
    lines = [f"step {step}  t={stamp:.2f}s  {mask}"]
    if out.safe_stop:
        lines.append("SAFE STOP: " + "; ".join(out.reasons))
    else:
        cost = "n/a" if out.costs is None else f"{float(out.costs[out.chosen_index].mean()):.2f}"
        dist = "n/a (exploration)" if out.distance is None else f"{out.distance:.2f}"
        lines.append(f"chosen #{out.chosen_index}  cost {cost}  distance {dist}")
        if out.costs is not None:
            lines.append("cost/wp " + " ".join(f"{c:.2f}" for c in out.costs[out.chosen_index]))
    masked = [f"{m} {out.health.modalities[m].reason}" for m in out.health.masked]
    if masked:
        lines.append("masked: " + ", ".join(masked))
    return lines


def render_step(image: np.ndarray, out: Any, camera: PinholeCamera, step: int, t0: float = 0.0,
                min_width: int = 640) -> np.ndarray:
    """The full replay frame: image + trajectories + bird's-eye inset + text (times relative to ``t0``).

    Small camera images are upscaled to ``min_width`` first so that lines and text stay legible."""
    if image.shape[1] < min_width:
        h = int(round(image.shape[0] * min_width / image.shape[1]))
        image = cv2.resize(image, (min_width, h), interpolation=cv2.INTER_LINEAR)
    drawn = draw_trajectories(image, out.trajectories, out.chosen_index, camera, out.costs, out.safe_stop)
    bev = draw_bev(out.trajectories, out.chosen_index, safe_stop=out.safe_stop)
    return draw_panel(drawn, step_lines(step, out.stamp - t0, out), bev)


def image_strip(frames: Sequence[np.ndarray], columns: int = 4, tile_width: int = 480) -> np.ndarray:
    """Tile frames (resized to ``tile_width``) into a grid, left to right, top to bottom."""
    if not frames:
        raise ValueError("image_strip needs at least one frame")
    h0, w0 = frames[0].shape[:2]
    th = int(round(h0 * tile_width / w0))
    tiles = [cv2.resize(f, (tile_width, th), interpolation=cv2.INTER_AREA) for f in frames]
    cols = max(1, min(columns, len(tiles)))
    rows = math.ceil(len(tiles) / cols)
    grid = np.zeros((rows * th, cols * tile_width, 3), np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        grid[r * th:(r + 1) * th, c * tile_width:(c + 1) * tile_width] = t
    return grid
