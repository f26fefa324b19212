"""PointPillars LiDAR encoder in pure PyTorch (no compiled ops), distilled into one token per scan.

Points are grouped into vertical pillars on a bird's-eye-view grid, each point is decorated with its offsets
from the pillar's mean and centre (Lang et al., 2019), a shared linear layer + max over the pillar gives a
pillar feature, the pillars are scattered onto a BEV canvas, a small 2-D CNN turns it into a feature map and
that map is distilled into one vector (``pool``: flattened whole, so the token says *where* things are, or
max and mean over the grid).
Everything is vectorised with scatter operations over the canvas cells: there is no per-point or per-pillar
Python loop and no cap on points per pillar. At inference the pillar net is folded algebraically
(:meth:`PointPillarsEncoder._pillars_folded`), which is exact and leaves ~1/3 of the per-point work. In
training the same fold applies (:meth:`PointPillarsEncoder._pillars_folded_train`): BatchNorm's batch statistics
of the linear layer's output follow from the 9 x 9 covariance of the decorated points, and the per-pillar max
has a backward (:class:`_PillarMax`) that reads only each pillar's winning points. Before it, the autograd
backward of the ``[points, 64]`` scatter-max was over half of a MAMMOTH training step on CPU.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import torch
from torch import nn

#: Training-time pillar nets: "folded" (fast, exact up to float rounding) and "decorated" (Lang et al. as written).
TRAIN_PILLAR_PATHS = ("folded", "decorated")

#: How the backbone's feature map becomes the token: "spatial" (a 1x1 convolution to ``pool_channels``, then
#: the whole map flattened into the projection: each BEV cell keeps its place) or "global" (max and mean over
#: the grid: where an obstacle lies survives only through the pillar net's absolute coordinates).
POOLS = ("spatial", "global")


class _PillarMax(torch.autograd.Function):
    """``top[c, k] = max over points i in cell c of (points @ m.t())[i, k]`` (``-inf`` for empty cells).

    Its backward is the gradient PyTorch's ``scatter_reduce(amax)`` gives (ties split evenly), taken only with
    respect to ``m``: the points are data, so the ``[P, C]`` gradient of the points' features is never formed
    beyond one masked gather, and there is no gradient of the canvas's initial value to compute.
    """

    @staticmethod
    def forward(ctx, points: torch.Tensor, m: torch.Tensor, cell: torch.Tensor, ncell: int) -> torch.Tensor:
        u = points @ m.t()  # [P, C]
        top = u.new_full((ncell, u.shape[1]), float("-inf"))
        top.scatter_reduce_(0, cell.unsqueeze(1).expand_as(u), u, reduce="amax", include_self=True)
        win = u == top.index_select(0, cell)  # each point's channels where it is its pillar's max
        ctx.save_for_backward(points, cell, win)
        ctx.ncell = ncell
        return top

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        points, cell, win = ctx.saved_tensors
        if not ctx.needs_input_grad[1]:
            return None, None, None, None
        nonempty = int(torch.bincount(cell, minlength=ctx.ncell).gt(0).sum())
        if int(win.sum()) != nonempty * win.shape[1]:  # exact ties (duplicate points): split like amax's backward
            ties = grad.new_zeros(grad.shape).index_add_(0, cell, win.to(grad.dtype))
            grad = grad / ties.clamp_min(1.0)
        gu = grad.index_select(0, cell).masked_fill_(~win, 0.0)
        return None, gu.t() @ points, None, None


class PointPillarsEncoder(nn.Module):
    """Encode flattened point clouds ``[P, 4]`` (x, y, z, intensity) of ``num_frames`` scans.

    Defaults are the paper's: voxel (0.32, 0.32, 4.0) m, x in [0, 25.6] m, y in [-17.92, 17.92] m, i.e. an
    80 x 112 grid with a single vertical bin.
    """

    def __init__(
        self,
        embed_dim: int = 256,
        voxel_size: Sequence[float] = (0.32, 0.32, 4.0),
        x_range: Sequence[float] = (0.0, 25.6),
        y_range: Sequence[float] = (-17.92, 17.92),
        z_range: Sequence[float] = (-2.0, 2.0),
        pillar_channels: int = 64,
        backbone_channels: Sequence[int] = (64, 128, 256),
        train_pillars: str = "folded",
        pool: str = "spatial",
        pool_channels: int = 32,
        pretrained_path: str | None = None,
        channels_last: bool = False,
    ) -> None:
        super().__init__()
        if train_pillars not in TRAIN_PILLAR_PATHS:
            raise ValueError(f"encoder.lidar.train_pillars={train_pillars!r}: expected one of {TRAIN_PILLAR_PATHS}")
        if pool not in POOLS:
            raise ValueError(f"encoder.lidar.pool={pool!r}: expected one of {POOLS}")
        if pool == "spatial" and int(pool_channels) < 1:
            raise ValueError(f"encoder.lidar.pool_channels={pool_channels} must be >= 1")
        self.train_pillars = train_pillars
        self.vx, self.vy = float(voxel_size[0]), float(voxel_size[1])
        self.x_range, self.y_range, self.z_range = tuple(x_range), tuple(y_range), tuple(z_range)
        self.nx = int(round((x_range[1] - x_range[0]) / self.vx))
        self.ny = int(round((y_range[1] - y_range[0]) / self.vy))
        self.pillar_channels = pillar_channels
        self.pfn = nn.Linear(9, pillar_channels, bias=False)
        self.pfn_norm = nn.BatchNorm1d(pillar_channels)
        layers: list[nn.Module] = []
        c_in = pillar_channels
        fy, fx = self.ny, self.nx  # feature-map size: every stage halves it (3x3, stride 2, padding 1)
        for c_out in backbone_channels:
            fy, fx = (fy + 1) // 2, (fx + 1) // 2
            layers += [
                nn.Conv2d(c_in, c_out, 3, stride=2, padding=1, bias=False),
                nn.BatchNorm2d(c_out),
                nn.ReLU(inplace=True),
                nn.Conv2d(c_out, c_out, 3, padding=1, bias=False),
                nn.BatchNorm2d(c_out),
                nn.ReLU(inplace=True),
            ]
            c_in = c_out
        self.backbone = nn.Sequential(*layers)
        if pool == "spatial":
            self.reduce: nn.Module | None = nn.Conv2d(c_in, int(pool_channels), 1)
            self.proj = nn.Linear(int(pool_channels) * fy * fx, embed_dim)
        else:
            self.reduce = None
            self.proj = nn.Linear(2 * c_in, embed_dim)
        self.settings = dict(embed_dim=int(embed_dim), voxel_size=[float(v) for v in voxel_size],
                             x_range=[float(v) for v in x_range], y_range=[float(v) for v in y_range],
                             z_range=[float(v) for v in z_range], pillar_channels=int(pillar_channels),
                             backbone_channels=[int(c) for c in backbone_channels], pool=pool,
                             pool_channels=int(pool_channels))
        # NHWC layout of the BEV CNN (model.channels_last): the same function to float32 rounding, faster on CPU;
        # a layout, not a shape, so it is not among the settings a readout must match
        self.channels_last = bool(channels_last)
        if self.channels_last:
            self.backbone.to(memory_format=torch.channels_last)
            if self.reduce is not None:
                self.reduce.to(memory_format=torch.channels_last)
        if pretrained_path:
            self.load_pretrained(pretrained_path)

    def load_pretrained(self, path: str | Path) -> None:
        """Start from the encoder of a scan readout (``mammoth-scan-ceiling DATASET --net pointpillars
        --save-model FILE.pt``: this encoder trained on single scans to the labels) or from a plain state dict
        of this class. A readout whose grid, channels or token differ is refused by name."""
        path = Path(path).expanduser()
        if not path.is_file():
            raise FileNotFoundError(f"LiDAR encoder weights {path} do not exist (model.encoders.lidar.pretrained_path)")
        blob: Any = torch.load(path, map_location="cpu", weights_only=True)
        if isinstance(blob, dict) and str(blob.get("format", "")).startswith("mammoth-scan-readout"):
            if blob.get("net") != "pointpillars":
                raise ValueError(f"{path}: a scan readout of net {blob.get('net')!r}, not of the PointPillars encoder")
            theirs = {k: blob["encoder"].get(k) for k in self.settings}
            differ = {k: (theirs[k], v) for k, v in self.settings.items() if theirs[k] is not None and theirs[k] != v}
            if differ:
                raise ValueError(f"{path}: the readout's encoder settings differ (theirs, ours): {differ}")
            blob = {k[len("encoder."):]: v for k, v in blob["state_dict"].items() if k.startswith("encoder.")}
        missing, unexpected = self.load_state_dict(blob, strict=False)
        if missing or unexpected:
            raise ValueError(f"{path} does not fit this PointPillars encoder: missing {missing[:3]}, unexpected {unexpected[:3]}")

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(ny, nx) cells of the BEV grid."""
        return self.ny, self.nx

    def crop(self, points: torch.Tensor, frame: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keep finite points inside the configured range."""
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        keep = (
            torch.isfinite(points).all(dim=1)
            & (x >= self.x_range[0]) & (x < self.x_range[1])
            & (y >= self.y_range[0]) & (y < self.y_range[1])
            & (z >= self.z_range[0]) & (z < self.z_range[1])
        )
        return points[keep], frame[keep]

    def bev(self, points: torch.Tensor, frame: torch.Tensor, num_frames: int) -> torch.Tensor:
        """Pillarise points into a ``[num_frames, C, ny, nx]`` BEV canvas (a channels-last view)."""
        with torch.autocast(points.device.type, enabled=False):  # pillars stay fp32 under mixed precision
            return self._bev(points, frame, num_frames)

    def _bev(self, points: torch.Tensor, frame: torch.Tensor, num_frames: int) -> torch.Tensor:
        points, frame = self.crop(points.float(), frame)
        ncell = num_frames * self.ny * self.nx
        if points.shape[0] == 0:
            canvas = points.new_zeros(ncell, self.pillar_channels, dtype=self.pfn.weight.dtype)
        else:
            ix = ((points[:, 0] - self.x_range[0]) / self.vx).long().clamp_(0, self.nx - 1)
            iy = ((points[:, 1] - self.y_range[0]) / self.vy).long().clamp_(0, self.ny - 1)
            # pillars are addressed by their canvas cell directly: no torch.unique (a sort) over the points
            cell = (frame * self.ny + iy) * self.nx + ix
            counts = torch.bincount(cell, minlength=ncell).to(points.dtype)
            # weighted bincounts: ~2x faster than index_add_ of [P, 3] rows on these CPUs
            sums = torch.stack([torch.bincount(cell, weights=points[:, i], minlength=ncell) for i in range(3)], 1)
            mean = sums / counts.clamp_min(1.0).unsqueeze(1)
            batch_stats = self.pfn_norm.training or not self.pfn_norm.track_running_stats
            if not self.training and not batch_stats:
                canvas = self._pillars_folded(points, cell, mean, ncell)
            # Only plain BatchNorm1d is folded: SyncBatchNorm (trainer=ddp) reduces its statistics across
            # ranks inside its own forward, which the fold would bypass.
            elif (batch_stats and self.train_pillars == "folded" and points.shape[0] > 1
                  and type(self.pfn_norm) is nn.BatchNorm1d):
                canvas = self._pillars_folded_train(points, ix, iy, cell, mean, ncell)
            else:
                canvas = self._pillars_decorated(points, ix, iy, cell, mean, ncell)
        return canvas.view(num_frames, self.ny, self.nx, -1).permute(0, 3, 1, 2)

    def _decorate(self, points, ix, iy, cell, mean) -> torch.Tensor:
        """``[P, 9]``: the point, its offset from its pillar's mean (x, y, z) and from the pillar's centre (x, y)."""
        centre_x = (ix.to(points.dtype) + 0.5) * self.vx + self.x_range[0]
        centre_y = (iy.to(points.dtype) + 0.5) * self.vy + self.y_range[0]
        return torch.cat(
            [
                points,
                points[:, :3] - mean[cell],
                (points[:, 0] - centre_x).unsqueeze(1),
                (points[:, 1] - centre_y).unsqueeze(1),
            ],
            dim=1,
        )

    def _pillars_decorated(self, points, ix, iy, cell, mean, ncell: int) -> torch.Tensor:
        """Lang et al.'s pillar feature net: decorate every point, linear + BN + ReLU, max per pillar."""
        decorated = self._decorate(points, ix, iy, cell, mean)
        feat = torch.relu(self.pfn_norm(self.pfn(decorated)))
        # ReLU output is >= 0, so a zero canvas with include_self gives the max per pillar and 0 elsewhere
        canvas = feat.new_zeros(ncell, self.pillar_channels)
        return canvas.scatter_reduce_(0, cell.unsqueeze(1).expand_as(feat), feat, reduce="amax", include_self=True)

    def _pillars_folded_train(self, points, ix, iy, cell, mean, ncell: int) -> torch.Tensor:
        """The decorated net with BatchNorm on batch statistics, folded like :meth:`_pillars_folded`.

        ``z = pfn(d)`` is linear in the decorated point ``d``, so BatchNorm's batch mean and (biased) variance
        of ``z`` are ``W mu_d`` and ``diag(W Sigma_d W^T)`` with the 9 x 9 covariance of ``d`` (no gradient:
        the points are data), differentiable in ``W`` and in BatchNorm's affine parameters exactly as the
        plain path is. The running statistics get the update ``nn.BatchNorm1d`` would make (unbiased variance).
        """
        w, bn = self.pfn.weight, self.pfn_norm
        with torch.no_grad():
            d = self._decorate(points, ix, iy, cell, mean)
            mu_d = d.mean(0)
            dc = d - mu_d
            cov = dc.t() @ dc / d.shape[0]
        mu = w @ mu_d
        var = ((w @ cov) * w).sum(1).clamp_min(0.0)
        if bn.training and bn.track_running_stats:
            with torch.no_grad():
                bn.num_batches_tracked.add_(1)
                f = 1.0 / float(bn.num_batches_tracked) if bn.momentum is None else float(bn.momentum)
                n = d.shape[0]
                bn.running_mean.mul_(1 - f).add_(mu.detach(), alpha=f)
                bn.running_var.mul_(1 - f).add_(var.detach() * (n / (n - 1)), alpha=f)
        gamma = bn.weight if bn.affine else torch.ones_like(mu)
        beta = bn.bias if bn.affine else torch.zeros_like(mu)
        s = gamma / torch.sqrt(var + bn.eps)
        t = beta - mu * s
        # Points as offsets r from their pillar's centre: z = A r + (per-pillar term), so the max runs over
        # small values and the large coordinates enter once per pillar (no cancellation of two large terms).
        with torch.no_grad():
            centre = torch.stack([(ix.to(points.dtype) + 0.5) * self.vx + self.x_range[0],
                                  (iy.to(points.dtype) + 0.5) * self.vy + self.y_range[0]], 1)
            r = torch.cat([points[:, :2] - centre, points[:, 2:]], 1)
            cells = torch.arange(ncell, device=points.device) % (self.ny * self.nx)
            cx = ((cells % self.nx).to(points.dtype) + 0.5) * self.vx + self.x_range[0]
            cy = ((cells // self.nx).to(points.dtype) + 0.5) * self.vy + self.y_range[0]
            per_cell = torch.stack([cx, cy, cx - mean[:, 0], cy - mean[:, 1], mean[:, 2], torch.ones_like(cx)], 1)
        a = torch.stack([w[:, 0] + w[:, 4] + w[:, 7], w[:, 1] + w[:, 5] + w[:, 8], w[:, 2] + w[:, 6], w[:, 3]], 1)
        top = _PillarMax.apply(r, a * s.unsqueeze(1), cell, ncell)
        w_cell = torch.stack([w[:, 0], w[:, 1], w[:, 4], w[:, 5], -w[:, 6]], 0) * s  # [5, C]
        w_pillar = torch.cat([w_cell, t.unsqueeze(0)], 0)  # [6, C]: [cx, cy, cx - mx, cy - my, mz, 1] @ w_pillar
        return torch.relu(torch.addmm(top, per_cell, w_pillar))  # empty cells: relu(-inf + finite) = 0

    def _pillars_folded(self, points, cell, mean, ncell: int) -> torch.Tensor:
        """The same function at inference (BatchNorm with running statistics), with far less per-point work.

        The decorations are affine in the point, so ``pfn(decorated) = A p + b(pillar)`` with ``b`` depending
        only on the pillar's mean and centre; BatchNorm is a per-channel affine ``s x + t``. Folding ``s`` into
        ``A`` makes ``max_i relu(s (A p_i + b) + t) = relu(max_i (sA p_i) + s b + t)`` exact (ReLU is
        monotone, and ``sA`` absorbs the sign of ``s``): per point only a 4-wide linear map and the max remain.
        """
        w, bn = self.pfn.weight, self.pfn_norm
        s = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        t = bn.bias - bn.running_mean * s
        a = torch.stack([w[:, 0] + w[:, 4] + w[:, 7], w[:, 1] + w[:, 5] + w[:, 8], w[:, 2] + w[:, 6], w[:, 3]], 1)
        u = points @ (a * s.unsqueeze(1)).t()  # [P, C]
        top = u.new_full((ncell, self.pillar_channels), float("-inf"))
        top.scatter_reduce_(0, cell.unsqueeze(1).expand_as(u), u, reduce="amax", include_self=True)
        # per pillar s*b + t = [mean, centre, 1] @ W_pillar, one small matmul over all cells
        cells = torch.arange(ncell, device=points.device) % (self.ny * self.nx)
        centre_x = ((cells % self.nx).to(points.dtype) + 0.5) * self.vx + self.x_range[0]
        centre_y = ((cells // self.nx).to(points.dtype) + 0.5) * self.vy + self.y_range[0]
        per_cell = torch.cat([mean, centre_x.unsqueeze(1), centre_y.unsqueeze(1), torch.ones_like(centre_x).unsqueeze(1)], 1)
        w_pillar = torch.cat([-(w[:, 4:9] * s.unsqueeze(1)).t(), t.unsqueeze(0)], 0)  # [6, C]
        return torch.relu(torch.addmm(top, per_cell, w_pillar))  # empty cells: relu(-inf + finite) = 0

    def forward(self, points: torch.Tensor, frame: torch.Tensor, num_frames: int) -> torch.Tensor:
        """``points [P,4]``, ``frame [P]`` in ``[0, num_frames)`` -> ``[num_frames, embed_dim]``."""
        if num_frames == 0:
            return points.new_zeros((0, self.proj.out_features))
        canvas = self.bev(points, frame, num_frames)
        if self.channels_last:
            canvas = canvas.contiguous(memory_format=torch.channels_last)
        return self.pool(self.backbone(canvas))

    def pool(self, features: torch.Tensor) -> torch.Tensor:
        """Backbone features ``[F, C, h, w]`` -> tokens ``[F, embed_dim]`` (see :data:`POOLS`)."""
        if self.reduce is not None:
            return self.proj(self.reduce(features).flatten(1))
        return self.proj(torch.cat([features.amax(dim=(2, 3)), features.mean(dim=(2, 3))], dim=1))
