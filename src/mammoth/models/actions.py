"""Normalisation of waypoint (+ traversability cost) sequences for the generative heads.

A trajectory of ``T`` waypoints ``(x_i, y_i)`` in metres (robot frame, x forward, y left) is turned into
per-step displacements and divided by the platform's step scale ``step_m`` = platform max speed x the time
between waypoints, as NoMaD normalises per dataset (its loaders divide by the dataset's waypoint spacing in
metres and its deployment multiplies by ``MAX_V / RATE``). A robot driving at its top speed thus moves one
unit per step whatever the platform: a 1.2 m/s simulator robot and an 8 m/s ATV both fill [-1, 1], so the
ATV is not clipped and the slow robot keeps its resolution. Values beyond +-1 (faster than the stated max
speed) are clipped, the DDPM head clips its samples to that range too; :meth:`ActionCodec.encode_with_clip`
reports the share clipped so the caller can warn. The cost ``c_i`` in [0, 1] becomes ``2 c_i - 1``.
Decoding integrates the displacements back to positions and maps the cost back to [0, 1].

``step`` may be one number (``step_m``) or, when training on several platforms at once, one value per
sample (the batch's ``action_scale``); decoding at run time uses ``step_m``, which the checkpoint carries.

Optionally (``model.action.standardise``) the (x, y) displacements are then standardised per axis,
``(d / step - center) / spread``, with the training labels' mean and standard deviation. A robot that mostly
drives straight has normalised displacements of about 0.8 +- 0.11 forward and 0 +- 0.11 sideways: against
the diffusion noise of unit variance a turn is a faint signal, and both heads learnt the speed and
predicted no turn at all (a plan head's lateral output had a standard deviation of 1 cm against the labels'
25 cm, report/cpu/REPRODUCE.md). Standardised, each axis varies by one unit. Samples are then clipped to
the range the clipped displacements map to (:attr:`ActionCodec.z_bounds`), not to [-1, 1].
"""

from __future__ import annotations

import torch


class ActionCodec:
    """Encode labels to the generator's normalised space and decode samples back to metres and cost."""

    def __init__(self, step_m: float, heuristic: bool, center: tuple[float, float] = (0.0, 0.0),
                 spread: tuple[float, float] = (1.0, 1.0)) -> None:
        if not step_m > 0:
            raise ValueError(f"model.action.step_m must be > 0 (platform max speed x waypoint period), got {step_m}")
        if len(center) != 2 or len(spread) != 2 or not all(float(v) > 0 for v in spread):
            raise ValueError(f"model.action center {center} / spread {spread}: two values each, spreads > 0")
        self.step_m = float(step_m)
        self.heuristic = heuristic
        self.center = tuple(float(v) for v in center)
        self.spread = tuple(float(v) for v in spread)

    @property
    def standardised(self) -> bool:
        """Whether the (x, y) channels are standardised (center/spread other than 0/1)."""
        return self.center != (0.0, 0.0) or self.spread != (1.0, 1.0)

    @property
    def z_bounds(self) -> tuple[list[float], list[float]]:
        """Per channel, the lowest and highest normalised value a clipped label can take (what samples are
        clipped to): [-1, 1] without standardisation, and for the cost channel."""
        lo = [(-1.0 - c) / s for c, s in zip(self.center, self.spread)]
        hi = [(1.0 - c) / s for c, s in zip(self.center, self.spread)]
        if self.heuristic:
            lo, hi = lo + [-1.0], hi + [1.0]
        return lo, hi

    def _standardise(self, raw: torch.Tensor, inverse: bool = False) -> torch.Tensor:
        if not self.standardised:
            return raw
        c = raw.new_tensor(self.center)
        s = raw.new_tensor(self.spread)
        return raw * s + c if inverse else (raw - c) / s

    @property
    def dim(self) -> int:
        """Channels per waypoint: (x, y, c) with the heuristic, (x, y) without."""
        return 3 if self.heuristic else 2

    def _scale(self, like: torch.Tensor, step: torch.Tensor | float | None) -> torch.Tensor | float:
        """``step`` broadcast against ``[..., T, 2]``: a per-sample ``[B]`` tensor gets two trailing axes."""
        if step is None:
            return self.step_m
        if isinstance(step, torch.Tensor):
            if bool((step <= 0).any()):
                raise ValueError("action_scale must be > 0 for every sample (platform max speed x waypoint period)")
            return step.to(like.dtype).reshape(*step.shape, *([1] * (like.dim() - step.dim())))
        return float(step)

    def encode_with_clip(self, waypoints: torch.Tensor, cost: torch.Tensor,
                         step: torch.Tensor | float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``waypoints [..., T, 2]``, ``cost [..., T]`` -> (``[..., T, dim]`` in :attr:`z_bounds`, share of the
        displacement values that exceeded +-1 and were clipped, a 0-d tensor)."""
        deltas = torch.diff(waypoints, dim=-2, prepend=torch.zeros_like(waypoints[..., :1, :]))
        raw = deltas / self._scale(deltas, step)
        clipped = (raw.abs() > 1.0).float().mean() if raw.numel() else raw.new_zeros(())
        z = self._standardise(raw.clamp(-1.0, 1.0))
        if self.heuristic:
            z = torch.cat([z, (2.0 * cost.clamp(0.0, 1.0) - 1.0).unsqueeze(-1)], dim=-1)
        return z, clipped

    def encode(self, waypoints: torch.Tensor, cost: torch.Tensor, step: torch.Tensor | float | None = None) -> torch.Tensor:
        """``waypoints [..., T, 2]``, ``cost [..., T]`` -> ``[..., T, dim]`` in :attr:`z_bounds`."""
        return self.encode_with_clip(waypoints, cost, step)[0]

    def decode(self, z: torch.Tensor, step: torch.Tensor | float | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``[..., T, dim]`` -> ``(waypoints [..., T, 2] in metres, cost [..., T] in [0, 1] or None)``.

        ``step`` defaults to ``step_m`` (the deployment platform's, from the checkpoint); a ``[B]`` tensor
        decodes each row of a ``[B, ...]`` sample with its own platform's scale."""
        xy = self._standardise(z[..., :2], inverse=True).clamp(-1.0, 1.0)
        waypoints = torch.cumsum(xy * self._scale(xy, step), dim=-2)
        cost = ((z[..., 2] + 1.0) / 2.0).clamp(0.0, 1.0) if self.heuristic else None
        return waypoints, cost
