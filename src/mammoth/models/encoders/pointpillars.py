"""PointPillars LiDAR encoder in pure PyTorch (no compiled ops), distilled into one token per scan.

Points are grouped into vertical pillars on a bird's-eye-view grid, each point is decorated with its offsets
from the pillar's mean and centre (Lang et al., 2019), a shared linear layer + max over the pillar gives a
pillar feature, the pillars are scattered onto a BEV canvas and a small 2-D CNN pools it into one vector.
Everything is vectorised with scatter operations over the canvas cells: there is no per-point or per-pillar
Python loop and no cap on points per pillar. At inference the pillar net is folded algebraically
(:meth:`PointPillarsEncoder._pillars_folded`), which is exact and leaves ~1/3 of the per-point work.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn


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
    ) -> None:
        super().__init__()
        self.vx, self.vy = float(voxel_size[0]), float(voxel_size[1])
        self.x_range, self.y_range, self.z_range = tuple(x_range), tuple(y_range), tuple(z_range)
        self.nx = int(round((x_range[1] - x_range[0]) / self.vx))
        self.ny = int(round((y_range[1] - y_range[0]) / self.vy))
        self.pillar_channels = pillar_channels
        self.pfn = nn.Linear(9, pillar_channels, bias=False)
        self.pfn_norm = nn.BatchNorm1d(pillar_channels)
        layers: list[nn.Module] = []
        c_in = pillar_channels
        for c_out in backbone_channels:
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
        self.proj = nn.Linear(2 * c_in, embed_dim)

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
            if self.training or not self.pfn_norm.track_running_stats:
                canvas = self._pillars_decorated(points, ix, iy, cell, mean, ncell)
            else:
                canvas = self._pillars_folded(points, cell, mean, ncell)
        return canvas.view(num_frames, self.ny, self.nx, -1).permute(0, 3, 1, 2)

    def _pillars_decorated(self, points, ix, iy, cell, mean, ncell: int) -> torch.Tensor:
        """Lang et al.'s pillar feature net: decorate every point, linear + BN + ReLU, max per pillar."""
        centre_x = (ix.to(points.dtype) + 0.5) * self.vx + self.x_range[0]
        centre_y = (iy.to(points.dtype) + 0.5) * self.vy + self.y_range[0]
        decorated = torch.cat(
            [
                points,
                points[:, :3] - mean[cell],
                (points[:, 0] - centre_x).unsqueeze(1),
                (points[:, 1] - centre_y).unsqueeze(1),
            ],
            dim=1,
        )
        feat = torch.relu(self.pfn_norm(self.pfn(decorated)))
        # ReLU output is >= 0, so a zero canvas with include_self gives the max per pillar and 0 elsewhere
        canvas = feat.new_zeros(ncell, self.pillar_channels)
        return canvas.scatter_reduce_(0, cell.unsqueeze(1).expand_as(feat), feat, reduce="amax", include_self=True)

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
        return self.pool(self.backbone(self.bev(points, frame, num_frames)))

    def pool(self, features: torch.Tensor) -> torch.Tensor:
        """Backbone features ``[F, C, h, w]`` -> tokens ``[F, embed_dim]`` (max and mean over the grid)."""
        return self.proj(torch.cat([features.amax(dim=(2, 3)), features.mean(dim=(2, 3))], dim=1))
