"""The navigation runtime: timestamped sensor data in, ranked candidate trajectories out.

Every step (:meth:`Navigator.step`) the newest healthy observation of every modality becomes the newest of
its ``K`` context frames (oldest first, as in training). With ``cache: true`` each observation is encoded
once, by the policy's own per-frame encoder (``encode_frames`` on a one-frame batch), and its token reused
while it stays in the context (the next ``K - 1`` steps). The result equals the uncached computation
(``policy.predict`` on the same context; tested to 1e-5 with explicit noise).

The goal token is NoMaD-style: the goal image stacked with the *current* RGB frame, so it is cached under
the key ``(goal id, current RGB observation id, current frame kept)`` and recomputed whenever the current
RGB frame changes; the goal image itself is resized once per goal.

With no usable perception modality (rgb, thermal, lidar) the runtime returns a safe stop (zero
trajectories, maximum cost, flagged) instead of asking the policy, and any non-finite policy output is
replaced by the same safe stop and reported.
"""

from __future__ import annotations

import time
from collections import OrderedDict, deque
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Protocol

import numpy as np
import torch

from mammoth.data.batch import MODALITIES
from mammoth.data.preprocess import decimate, depth_to_u8, resize_frame, thermal_to_u8
from mammoth.data.sources import ThermalNormalisation
from mammoth.models.fusion.transformer import FusionOutput
from mammoth.models.heads.dense_sampler import DenseSampler
from mammoth.models.policy import MammothPolicy
from mammoth.navigation.config import as_plain
from mammoth.navigation.health import OK, HealthReport, SensorHealth, validate_raw

PERCEPTION = ("rgb", "thermal", "lidar", "depth")
RUNTIME_MODALITIES = (*MODALITIES, "depth")  # rgb, thermal, lidar, velocity + FlowNav's depth prior


# ------------------------------------------------------------------------------------------ preprocessing
def prepare_rgb(img: np.ndarray, size: int) -> np.ndarray:
    """HxWx3 uint8 RGB -> ``[3, size, size]`` uint8."""
    return np.ascontiguousarray(resize_frame(img, size).transpose(2, 0, 1))


def prepare_depth(img: np.ndarray, size: int, max_m: float) -> np.ndarray:
    """HxW float32 metres (or uint16 millimetres) -> ``[1, size, size]`` uint8, exactly as the data pipeline
    stores depth (:func:`mammoth.data.preprocess.depth_to_u8`, then ``resize_frame``). The per-pixel
    conversion runs after the resize's decimation stage, which it commutes with (fewer pixels, same result)."""
    small = decimate(img, size)
    return resize_frame(depth_to_u8(small, str(small.dtype), max_m), size)[None]


def prepare_thermal(img: np.ndarray, size: int, norm: ThermalNormalisation) -> np.ndarray:
    """HxW uint8 (passed through) / uint16 counts / float32 kelvin -> ``[1, size, size]`` uint8, normalised
    exactly as the data pipeline does (:func:`mammoth.data.preprocess.thermal_to_u8`, then ``resize_frame``;
    the normalisation is per pixel, so it runs after the decimation stage)."""
    u8 = thermal_to_u8(decimate(img, size), SimpleNamespace(thermal=norm))  # type: ignore[arg-type]
    return resize_frame(u8, size)[None]


def _in_inference_mode(work):
    with torch.inference_mode():  # grad mode is per thread
        return work()


# ------------------------------------------------------------------------------------------ outputs
@dataclass
class NavigatorOutput:
    """What one step proposes (numpy, robot frame: x forward, y left, metres)."""

    stamp: float
    trajectories: np.ndarray  # [S, T, 2]
    costs: np.ndarray | None  # [S, T] predicted traversability cost in [0, 1]; None without the heuristic
    chosen_index: int
    chosen: np.ndarray  # [T, 2]
    distance: float | None  # predicted temporal distance to the goal (goal mode only)
    keep: np.ndarray  # [M, K] bool: which context frames of each policy modality were used
    modalities: list[str]  # row names of ``keep``
    goal_used: bool
    health: HealthReport
    safe_stop: bool = False
    reasons: list[str] = field(default_factory=list)
    goal_reached: bool = False
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def mask(self) -> dict[str, bool]:
        """Per modality: was its current frame used."""
        return {m: bool(self.keep[i, -1]) for i, m in enumerate(self.modalities)}


# ------------------------------------------------------------------------------------------ backends
class PolicyBackend(Protocol):
    """What the Navigator needs from a policy; implemented eagerly here and by the exports (TorchScript,
    ``torch.export``, ONNX Runtime: :mod:`mammoth.navigation.export`, :mod:`mammoth.navigation.onnx_backend`)."""

    modalities: list[str]
    context: int
    embed_dim: int
    horizon: int
    action_dim: int
    noise_steps: int
    has_goal_encoder: bool
    heuristic: bool

    def encode_frame(self, modality: str, frame: torch.Tensor) -> torch.Tensor: ...
    def encode_goals(self, current: torch.Tensor, goals: torch.Tensor, current_keep: bool) -> torch.Tensor: ...
    def fuse(self, frame_tokens: torch.Tensor, keep: torch.Tensor, goal_tok: torch.Tensor, goal_keep: torch.Tensor) -> torch.Tensor: ...
    def sample(self, context: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]: ...
    def distance(self, context: torch.Tensor) -> torch.Tensor: ...


def frame_batch(modality: str, frame: torch.Tensor) -> dict[str, torch.Tensor]:
    """A one-frame (B=1, K=1) batch holding ``frame`` for ``encode_frames``."""
    if modality == "lidar":
        return {"lidar_points": frame, "lidar_frame": torch.zeros(frame.shape[0], dtype=torch.long)}
    if modality == "velocity":
        return {"velocity": frame.reshape(1, 1, 1)}
    return {modality: frame.unsqueeze(0).unsqueeze(0)}


class EagerBackend:
    """The policy's own modules, called piece by piece (the reference the cache is tested against)."""

    def __init__(self, policy: MammothPolicy, dense_head: bool = False) -> None:
        self.policy = policy.eval()
        # the head's exact dense-map form (mammoth.models.heads.dense_sampler); snapshots the weights now
        self.sampler = DenseSampler(policy.head, policy.horizon) if dense_head else None
        self.modalities = list(policy.modalities)
        self.context, self.embed_dim, self.horizon = policy.context, policy.embed_dim, policy.horizon
        self.action_dim = policy.codec.dim
        self.noise_steps = policy.head.noise_shape_steps
        self.has_goal_encoder = policy.goal_encoder is not None
        self.heuristic = policy.codec.heuristic
        self.device = next(policy.parameters()).device
        self._one = torch.ones(1, 1, dtype=torch.bool, device=self.device)

    def encode_frame(self, modality: str, frame: torch.Tensor) -> torch.Tensor:
        batch = {k: v.to(self.device, non_blocking=True) for k, v in frame_batch(modality, frame).items()}
        return self.policy.encode_frames(modality, batch, self._one)[0, 0]

    def encode_goals(self, current: torch.Tensor, goals: torch.Tensor, current_keep: bool) -> torch.Tensor:
        """Goal tokens ``[N, D]`` of ``N`` goal images with the same current frame, in one forward."""
        n, dev = goals.shape[0], self.device
        keep = torch.full((n,), bool(current_keep), device=dev)
        cur = current.to(dev)[None].expand(n, -1, -1, -1)
        return self.policy.encode_goal(cur, goals.to(dev), keep, torch.ones(n, dtype=torch.bool, device=dev))

    def fuse(self, frame_tokens, keep, goal_tok, goal_keep) -> torch.Tensor:
        p, dev = self.policy, self.device
        frame_tokens, keep, goal_tok, goal_keep = (t.to(dev) for t in (frame_tokens, keep, goal_tok, goal_keep))
        tokens, valid = p.assemble([frame_tokens[:, i] for i in range(len(self.modalities))], goal_tok, keep, goal_keep)
        return p.fusion(tokens, valid, p.router_ids).context

    def sample(self, context, noise):
        p = self.policy
        if self.sampler is not None:
            z = self.sampler(context, noise.to(self.device))
            waypoints, costs = p.codec.decode(z)
            return waypoints, costs, p.rank(waypoints, costs)
        pred = p.predict_from_context(FusionOutput(context, context.new_zeros(()), None), noise.shape[1] // context.shape[0],
                                      noise.to(self.device))
        return pred.trajectories, pred.costs, pred.chosen_index

    def distance(self, context) -> torch.Tensor:
        return self.policy.distance_head(context).squeeze(-1)


# ------------------------------------------------------------------------------------------ runtime
@dataclass
class _Obs:
    obs_id: int
    stamp: float
    tensor: torch.Tensor | None  # prepared frame (None when the arrival check failed)
    reason: str
    detail: str


class Navigator:
    """Multi-modal navigation runtime around a :class:`MammothPolicy` (or any :class:`PolicyBackend`).

    Args:
        policy: the policy (EMA weights for deployment: ``MammothModule.eval_policy``) or a backend.
        cfg: the navigation config (``conf/navigation/default.yaml``), a DictConfig or plain mapping.
        seed: seed of the noise generator used when ``step`` gets no explicit noise.

    Feed data with :meth:`observe` (``rgb`` HxWx3 uint8, ``thermal`` HxW uint8/uint16, ``lidar`` (N, 4)
    float32 in the vehicle frame, ``velocity`` m/s) and the goal with :meth:`set_goal`; then call
    :meth:`step` at the policy rate.
    """

    def __init__(self, policy: MammothPolicy | PolicyBackend, cfg: Mapping[str, Any] | Any, seed: int = 0) -> None:
        cfg = as_plain(cfg)
        self.cfg = cfg
        inf = cfg.get("inference", {}) or {}
        if inf.get("threads"):
            torch.set_num_threads(int(inf["threads"]))
        if isinstance(policy, MammothPolicy):
            backend = inf.get("backend", "eager")
            if backend not in ("eager", "traced", "onnx", "export"):
                raise ValueError(f"inference.backend={backend!r}: expected eager, traced, onnx or export")
            if inf.get("mixed_bf16") and backend != "traced":
                raise ValueError(f"inference.mixed_bf16 needs inference.backend=traced (the {backend} backend is "
                                 "exact fp32)")
            if backend == "traced":
                from mammoth.navigation.export import TracedBackend

                self.backend: Any = TracedBackend.from_policy(policy, int(cfg["num_samples"]), int(cfg["image_size"]),
                                                              bool(inf.get("channels_last", True)),
                                                              bool(inf.get("mixed_bf16", False)))
            elif backend == "onnx":  # ONNX Runtime sessions of the exported components (onnx_backend.py)
                from mammoth.navigation.onnx_backend import OnnxBackend

                self.backend = OnnxBackend.from_policy(policy, int(cfg["num_samples"]), int(cfg["image_size"]), inf)
            elif backend == "export":  # the torch.export programs
                from mammoth.navigation.onnx_backend import ExportedProgramBackend

                self.backend = ExportedProgramBackend.from_policy(policy, int(cfg["num_samples"]), int(cfg["image_size"]))
            else:
                self.backend = EagerBackend(policy, dense_head=bool(inf.get("dense_head", False)))
            self.policy: MammothPolicy | None = policy
        else:
            self.backend, self.policy = policy, None
        b = self.backend
        self.modalities: list[str] = list(b.modalities)
        unknown = [m for m in self.modalities if m not in RUNTIME_MODALITIES]
        if unknown:
            raise ValueError(f"the runtime feeds {list(RUNTIME_MODALITIES)}; policy also wants {unknown}")
        self.K = int(b.context)
        self.num_samples = int(cfg["num_samples"])
        self.image_size = int(cfg["image_size"])
        self.use_cache = bool(cfg["cache"])
        self.mask_history = bool(cfg["mask_history_on_fault"])
        h = cfg["health"]
        self.health = SensorHealth(h["max_age_s"], h["frozen_count"], int(h.get("min_lidar_points", 1)))
        self.thermal_norm = ThermalNormalisation(**{k: float(v) for k, v in cfg["thermal"].items()})
        self.safe_cost = float(cfg["safe_stop"]["cost"])
        self.depth_max_m = float(cfg.get("depth_max_m", 20.0))
        self.generator = torch.Generator().manual_seed(seed)
        self._pool = self._encoder_pool(int(inf.get("encoder_threads") or 0))
        self.reset()

    @staticmethod
    def _encoder_pool(workers: int) -> ThreadPoolExecutor | None:
        """Worker threads that encode a step's new frames and goal concurrently, one intra-op thread each.

        The per-frame encoders are small (EfficientNet-B0 at 96x96, PointPillars) and scale poorly over
        intra-op threads, so running independent ones side by side uses the cores better (measured in
        benchmarks/bench_policy.py). Results are identical: each encoder runs exactly as it would alone.
        """
        if workers <= 1:
            return None
        return ThreadPoolExecutor(workers, thread_name_prefix="mammoth-encoder", initializer=torch.set_num_threads,
                                  initargs=(1,))

    def close(self) -> None:
        """Stop the encoder threads (if any); the Navigator must not be stepped afterwards."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    # ------------------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget every observation, the context, the caches and the goal."""
        self._next_id = 0
        self._latest: dict[str, _Obs] = {}
        self._frames: dict[int, torch.Tensor] = {}  # obs id -> prepared tensor (only ids in a context ring)
        self._rings: dict[str, deque] = {m: deque([None] * self.K, maxlen=self.K) for m in self.modalities}
        self._tokens: OrderedDict[int, torch.Tensor] = OrderedDict()
        self._goal_tokens_cache: OrderedDict[tuple, torch.Tensor] = OrderedDict()
        self._goal: tuple[int, torch.Tensor] | None = None
        self._goal_ids: dict[int, int] = {}
        self.health.reset()
        self.stats = {"frames_encoded": 0, "goals_encoded": 0}

    def _new_id(self) -> int:
        self._next_id += 1
        return self._next_id

    def observe(self, modality: str, stamp: float, data: Any) -> str:
        """Add an observation; returns the arrival verdict (``ok`` or why it will be masked)."""
        if modality not in RUNTIME_MODALITIES:
            raise KeyError(f"unknown modality {modality!r}; expected one of {list(RUNTIME_MODALITIES)}")
        reason, detail = validate_raw(modality, data, self.health.min_lidar_points)
        tensor, hash_src = None, None
        if reason == OK:
            tensor, hash_src = self._prepare(modality, data)
            reason, detail = self.health.check(modality, data, hash_src)
        self._latest[modality] = _Obs(self._new_id(), float(stamp), tensor, reason, detail)
        return reason

    def _prepare(self, modality: str, data: Any) -> tuple[torch.Tensor, np.ndarray]:
        s = self.image_size
        if modality == "rgb":
            arr = prepare_rgb(data, s)
            return torch.from_numpy(arr), arr
        if modality == "thermal":
            arr = prepare_thermal(np.asarray(data), s, self.thermal_norm)
            return torch.from_numpy(arr), arr
        if modality == "depth":
            arr = prepare_depth(np.asarray(data), s, self.depth_max_m)
            return torch.from_numpy(arr), arr
        if modality == "lidar":
            arr = np.ascontiguousarray(data, dtype=np.float32)
            # (0, 0, 0) marks a lost return (Livox, the simulator); the bag decoders drop them too
            hit = (arr[:, 0] != 0) | (arr[:, 1] != 0) | (arr[:, 2] != 0)
            if not hit.all():
                arr = np.ascontiguousarray(arr[hit])
            return torch.from_numpy(arr), arr
        arr = np.asarray(data, dtype=np.float32).reshape(1)
        return torch.from_numpy(arr.copy()), arr

    def set_goal(self, image: np.ndarray | None, goal_id: int | None = None) -> int | None:
        """Set (HxWx3 uint8 RGB) or clear (None) the goal image; returns its id (reuse it to keep the cache)."""
        if image is None:
            self._goal = None
            return None
        gid = self._new_id() if goal_id is None else int(goal_id)
        self._goal = (gid, torch.from_numpy(prepare_rgb(image, self.image_size)))
        return gid

    # ------------------------------------------------------------------------------ context
    def _advance_context(self, now: float) -> tuple[HealthReport, np.ndarray]:
        """Push the newest healthy observation of every policy modality into its ring; build ``keep``."""
        report = HealthReport()
        for m in self.modalities:
            obs = self._latest.get(m)
            verdict = self.health.assess(m, obs.stamp if obs else None, obs.reason if obs else OK,
                                         obs.detail if obs else "", now)
            report.modalities[m] = verdict
            ring = self._rings[m]
            if verdict.ok and obs is not None:
                ring.append(obs.obs_id)
                self._frames[obs.obs_id] = obs.tensor  # type: ignore[assignment]
            else:
                ring.append(None)
        for m in RUNTIME_MODALITIES:  # health of modalities the policy does not use, for the report
            if m not in report.modalities and m in self._latest:
                obs = self._latest[m]
                report.modalities[m] = self.health.assess(m, obs.stamp, obs.reason, obs.detail, now)
        live = {i for r in self._rings.values() for i in r if i is not None}
        for i in [i for i in self._frames if i not in live]:
            del self._frames[i]
        for i in [i for i in self._tokens if i not in live]:
            del self._tokens[i]
        keep = np.array([[i is not None for i in self._rings[m]] for m in self.modalities], dtype=bool)
        if self.mask_history:
            for r, m in enumerate(self.modalities):
                if not report.modalities[m].ok:
                    keep[r] = False
        return report, keep

    def _encode(self, keep: np.ndarray, goals: Sequence[tuple[int, torch.Tensor]] = ()) -> torch.Tensor | None:
        """Encode every kept frame not cached yet and the goals' tokens not cached for the current frame, as
        one batch of jobs (side by side on the encoder threads when there are any); returns the goal
        tokens ``[N, D]`` in ``goals`` order (``None`` without goals)."""
        new_frames: dict[int, str] = {}  # observation id -> modality, each new frame once
        for r, m in enumerate(self.modalities):
            for k, oid in enumerate(self._rings[m]):
                if keep[r, k] and oid not in self._tokens:
                    new_frames.setdefault(oid, m)
        # longest work first (LiDAR, then the goal encoder) so that the threads finish together
        order = sorted(new_frames, key=lambda oid: new_frames[oid] != "lidar")
        jobs = [lambda oid=oid: self.backend.encode_frame(new_frames[oid], self._frames[oid]) for oid in order]
        toks: list[torch.Tensor | None] = []
        miss: list[int] = []
        goal_at = min(1, len(jobs))  # the goal job goes right after the LiDAR frame's
        if goals:
            current, ckeep, cid = self._current_rgb(keep)
            keys = [(gid, cid, ckeep) for gid, _ in goals]
            toks = [self._goal_tokens_cache.get(key) if self.use_cache else None for key in keys]
            miss = [i for i, t in enumerate(toks) if t is None]
            if miss:
                stacked = torch.stack([goals[i][1] for i in miss])
                jobs.insert(goal_at, lambda: self.backend.encode_goals(current, stacked, ckeep))
        results = self._run(jobs)
        goal_out = results.pop(goal_at) if miss else None
        for oid, tok in zip(order, results):
            self._tokens[oid] = tok
        self.stats["frames_encoded"] += len(order)
        if goal_out is not None:
            self.stats["goals_encoded"] += len(miss)
            for j, i in enumerate(miss):
                toks[i] = goal_out[j]
                if self.use_cache:
                    self._goal_tokens_cache[keys[i]] = goal_out[j]
            while len(self._goal_tokens_cache) > 64:  # bounded: topological maps query a window of goals
                self._goal_tokens_cache.popitem(last=False)
        return torch.stack(toks) if goals else None  # type: ignore[arg-type]

    def _run(self, jobs: list) -> list:
        """Results of ``jobs`` in order: on the encoder threads if there are any, else one after another."""
        if self._pool is None or len(jobs) < 2:
            return [job() for job in jobs]
        return [f.result() for f in [self._pool.submit(_in_inference_mode, job) for job in jobs]]

    def _frame_tokens(self, keep: np.ndarray) -> torch.Tensor:
        """``[1, M, K, D]`` tokens of the kept context frames (zeros elsewhere); call :meth:`_encode` first."""
        out = torch.zeros(1, len(self.modalities), self.K, self.backend.embed_dim, device=getattr(self.backend, "device", None))
        for r, m in enumerate(self.modalities):
            for k, oid in enumerate(self._rings[m]):
                if keep[r, k]:
                    out[0, r, k] = self._tokens[oid]
        return out

    def _current_rgb(self, keep: np.ndarray) -> tuple[torch.Tensor, bool, int]:
        """The current RGB frame stacked into the goal encoder, whether it is kept, and its observation id."""
        if "rgb" in self.modalities:
            r = self.modalities.index("rgb")
            oid = self._rings["rgb"][-1]
            if keep[r, -1] and oid is not None:
                return self._frames[oid], True, oid
            return torch.zeros(3, self.image_size, self.image_size, dtype=torch.uint8), False, -1
        obs = self._latest.get("rgb")
        if obs is not None and obs.tensor is not None:
            return obs.tensor, True, obs.obs_id
        return torch.zeros(3, self.image_size, self.image_size, dtype=torch.uint8), True, -1

    # ------------------------------------------------------------------------------ step
    def noise_shape(self, batch: int = 1) -> tuple[int, int, int, int]:
        """Shape of the explicit noise :meth:`step` accepts."""
        b = self.backend
        return (b.noise_steps, batch * self.num_samples, b.horizon, b.action_dim)

    def context_batch(self, keep: np.ndarray | None = None) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
        """The current context as a contract batch plus ``(keep [1,M,K], goal_keep [1])`` for ``policy.predict``.

        Used by the uncached path and by the tests that compare the cached runtime with ``policy.predict``.
        """
        s, K = self.image_size, self.K
        if keep is None:
            keep = self._last_keep
        batch: dict[str, torch.Tensor] = {
            "rgb": torch.zeros(1, K, 3, s, s, dtype=torch.uint8),
            "thermal": torch.zeros(1, K, 1, s, s, dtype=torch.uint8),
            "velocity": torch.zeros(1, K, 1),
            "available": torch.zeros(1, len(MODALITIES), K, dtype=torch.bool),
        }
        if "depth" in self.modalities:
            batch["depth"] = torch.zeros(1, K, 1, s, s, dtype=torch.uint8)
            batch["depth_available"] = torch.zeros(1, K, dtype=torch.bool)  # missing depth is unavailable
        pts, frames = [torch.zeros(0, 4)], [torch.zeros(0, dtype=torch.long)]
        for r, m in enumerate(self.modalities):
            for k, oid in enumerate(self._rings[m]):
                if oid is None or not keep[r, k]:
                    continue
                t = self._frames[oid]
                if m in MODALITIES:
                    batch["available"][0, MODALITIES.index(m), k] = True
                elif m == "depth":  # depth has no row in `available`: its own flag
                    batch["depth_available"][0, k] = True
                if m == "lidar":
                    pts.append(t)
                    frames.append(torch.full((t.shape[0],), k, dtype=torch.long))
                elif m == "velocity":
                    batch["velocity"][0, k, 0] = t[0]
                else:
                    batch[m][0, k] = t
        if "rgb" not in self.modalities:
            batch["rgb"][0, -1] = self._current_rgb(keep)[0]
        batch["lidar_points"], batch["lidar_frame"] = torch.cat(pts), torch.cat(frames)
        goal = self._goal
        batch["goal_rgb"] = goal[1][None] if goal else torch.zeros(1, 3, s, s, dtype=torch.uint8)
        batch["goal_available"] = torch.tensor([goal is not None and self.backend.has_goal_encoder])
        return batch, torch.from_numpy(keep)[None], batch["goal_available"].clone()

    def step(self, now: float, noise: torch.Tensor | None = None) -> NavigatorOutput:
        """Advance the context to time ``now`` (s, same clock as the stamps) and propose trajectories."""
        t0 = time.perf_counter()
        report, keep = self._advance_context(now)
        self._last_keep = keep
        if not self._perception_left(keep):
            return self._safe_stop(now, keep, report, ["no usable perception modality (rgb, thermal, lidar)"])
        if noise is None:
            noise = torch.randn(self.noise_shape(), generator=self.generator)
        goal_used = self._goal is not None and self.backend.has_goal_encoder
        timings: dict[str, float] = {}
        with torch.inference_mode():
            if self.use_cache or self.policy is None:
                goal_tok = self._encode(keep, [self._goal] if goal_used else [])  # type: ignore[list-item]
                if goal_tok is None:
                    goal_tok = torch.zeros(1, self.backend.embed_dim, device=getattr(self.backend, "device", None))
                tokens = self._frame_tokens(keep)
                t1 = time.perf_counter()  # frames and goal are encoded together (side by side with threads)
                context = self.backend.fuse(tokens, torch.from_numpy(keep)[None], goal_tok, torch.tensor([goal_used]))
                t2 = time.perf_counter()
                traj, costs, idx = self.backend.sample(context, noise)
                dist = self.backend.distance(context)
                t3 = time.perf_counter()
                timings = {"encode": (t1 - t0) * 1e3, "fusion": (t2 - t1) * 1e3, "head": (t3 - t2) * 1e3}
            else:
                dev = next(self.policy.parameters()).device
                batch, k, gk = (x if isinstance(x, torch.Tensor) else {n: v.to(dev) for n, v in x.items()}
                                for x in self.context_batch(keep))
                pred = self.policy.predict(batch, k.to(dev), gk.to(dev), num_samples=self.num_samples, noise=noise.to(dev))
                traj, costs, idx, dist = pred.trajectories, pred.costs, pred.chosen_index, pred.distance
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return self._output(now, keep, report, traj, costs, idx, dist, goal_used, timings)

    # ------------------------------------------------------------------------------ topological goals
    def goal_distances(self, goals: Sequence[tuple[int, np.ndarray | torch.Tensor]], now: float | None = None) -> np.ndarray:
        """Predicted distance from the current context to each ``(goal id, image)``: one batched forward.

        Call after :meth:`step` (uses its context) or pass ``now`` to advance the context first.
        """
        if now is not None:
            self._last_report, self._last_keep = self._advance_context(now)
        keep = self._last_keep
        if not self.backend.has_goal_encoder:
            raise ValueError("this policy has no goal encoder, so it cannot localise against goal images")
        with torch.inference_mode():
            goal_list = [(gid, self._goal_tensor(gid, img)) for gid, img in goals]
            goal_toks = self._encode(keep, goal_list)
            tokens = self._frame_tokens(keep)
            b = goal_toks.shape[0]
            context = self.backend.fuse(tokens.expand(b, -1, -1, -1), torch.from_numpy(keep)[None].expand(b, -1, -1),
                                        goal_toks, torch.ones(b, dtype=torch.bool))
            return self.backend.distance(context).float().cpu().numpy().astype(np.float64)

    def _goal_tensor(self, gid: int, img: np.ndarray | torch.Tensor) -> torch.Tensor:
        if isinstance(img, torch.Tensor):
            return img
        return torch.from_numpy(prepare_rgb(img, self.image_size))

    def step_topological(self, now: float, planner: Any, noise: torch.Tensor | None = None) -> tuple[NavigatorOutput, Any]:
        """One step of topological navigation: localise over the planner's window (one batched forward),
        pick the subgoal, and propose trajectories towards it. Returns ``(output, plan)``."""
        report, keep = self._advance_context(now)
        self._last_keep = keep
        if not self._perception_left(keep):
            out = self._safe_stop(now, keep, report, ["no usable perception modality (rgb, thermal, lidar)"])
            return out, None
        window = planner.candidates()
        dists = self.goal_distances([(planner.node_id(i), planner.topomap.images[i]) for i in window])
        plan = planner.update(dists)
        sub = plan.subgoal
        self._goal = (planner.node_id(sub), self._goal_tensor(planner.node_id(sub), planner.topomap.images[sub]))
        # the subgoal's goal token is cached by goal_distances, so this step re-encodes nothing
        out = self._step_prepared(now, keep, report, noise)
        out.goal_reached = plan.reached
        return out, plan

    def _step_prepared(self, now, keep, report, noise) -> NavigatorOutput:
        t0 = time.perf_counter()
        if noise is None:
            noise = torch.randn(self.noise_shape(), generator=self.generator)
        with torch.inference_mode():
            goal_tok = self._encode(keep, [self._goal])  # type: ignore[list-item]
            tokens = self._frame_tokens(keep)
            context = self.backend.fuse(tokens, torch.from_numpy(keep)[None], goal_tok, torch.tensor([True]))
            traj, costs, idx = self.backend.sample(context, noise)
            dist = self.backend.distance(context)
        return self._output(now, keep, report, traj, costs, idx, dist, True, {"total": (time.perf_counter() - t0) * 1e3})

    # ------------------------------------------------------------------------------ outputs
    def _perception_left(self, keep: np.ndarray) -> bool:
        return any(keep[r].any() for r, m in enumerate(self.modalities) if m in PERCEPTION)

    def _output(self, now, keep, report, traj, costs, idx, dist, goal_used, timings) -> NavigatorOutput:
        traj_np = traj[0].float().cpu().numpy()
        costs_np = None if costs is None else costs[0].float().cpu().numpy()
        dist_v = float(dist[0]) if goal_used else None
        bad = []
        if not np.isfinite(traj_np).all():
            bad.append("trajectories")
        if costs_np is not None and not np.isfinite(costs_np).all():
            bad.append("costs")
        if dist_v is not None and not np.isfinite(dist_v):
            bad.append("distance")
        if bad:
            return self._safe_stop(now, keep, report, [f"non-finite policy output ({', '.join(bad)})"], goal_used)
        i = int(idx[0])
        return NavigatorOutput(now, traj_np, costs_np, i, traj_np[i].copy(), dist_v, keep, list(self.modalities),
                               goal_used, report, timings_ms=timings)

    def _safe_stop(self, now, keep, report, reasons, goal_used: bool = False) -> NavigatorOutput:
        T = self.backend.horizon
        traj = np.zeros((self.num_samples, T, 2), np.float32)
        costs = np.full((self.num_samples, T), self.safe_cost, np.float32) if self.backend.heuristic else None
        return NavigatorOutput(now, traj, costs, 0, traj[0].copy(), None, keep, list(self.modalities), goal_used,
                               report, safe_stop=True, reasons=list(reasons))
