"""Trajectory generators conditioned on the fused context: DDPM (MAMMOTH, NoMaD) and flow matching (FlowNav).

Both generate ``num_samples`` normalised action sequences ``[B, S, T, C]`` per observation, batching every
sample of every observation through the U-Net in a single call per denoising step. All randomness can be
passed in as a ``noise`` tensor so that exported models can be compared bit-for-bit with this one.
"""

from __future__ import annotations

import torch
from torch import nn

from mammoth.models.heads.unet1d import ConditionalUnet1D


def masked_mse(pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the entries where ``weight`` is 1.

    ``weight`` is ``[B]`` (whole samples: equals the mean over kept samples of each sample's mean) or any
    shape that broadcasts from the left against ``pred`` (e.g. ``[B, T, C]``: the cost channel of waypoints
    with unknown cost left out while their (x, y) channels still count)."""
    err = (pred - target) ** 2
    w = weight.to(err.dtype)
    w = w.reshape(*w.shape, *([1] * (err.dim() - w.dim()))).expand_as(err)
    return (err * w).sum() / w.sum().clamp_min(1.0)


def sampling_noise(head: nn.Module, cond: torch.Tensor, num_samples: int, noise: torch.Tensor | None,
                   generator: torch.Generator | None) -> torch.Tensor:
    """All the noise one sampling run consumes, ``[head.noise_shape_steps, B*S, T, C]``: the given tensor
    (checked) or fresh draws (from ``generator`` on the CPU when one is given, for reproducibility)."""
    shape = (head.noise_shape_steps, cond.shape[0] * num_samples, head.horizon, head.action_dim)
    if noise is None:
        return torch.randn(shape, generator=generator, device=cond.device if generator is None else "cpu").to(cond.device)
    if tuple(noise.shape) != shape:
        raise ValueError(f"noise has shape {tuple(noise.shape)}, expected {shape}")
    return noise


class IterativeHead(nn.Module):
    """The sampling loop shared by the heads: start from noise, apply the head's ``update`` once per entry of
    ``sampling_times()`` (the step value the U-Net sees), then ``finish``. Subclasses define those and
    ``net``; :class:`~mammoth.models.heads.dense_sampler.DenseSampler` runs the same three on its fast U-Net."""

    net: ConditionalUnet1D
    horizon: int
    action_dim: int

    def set_sample_range(self, low: list[float], high: list[float]) -> None:
        """Per channel, the range samples are clipped to (default [-1, 1]: the codec's unstandardised range;
        see :attr:`~mammoth.models.actions.ActionCodec.z_bounds`)."""
        if len(low) != self.action_dim or len(high) != self.action_dim:
            raise ValueError(f"sample range needs {self.action_dim} values per bound, got {low} / {high}")
        self.register_buffer("sample_low", torch.tensor(low, dtype=torch.float32), persistent=False)
        self.register_buffer("sample_high", torch.tensor(high, dtype=torch.float32), persistent=False)

    def clip(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` clipped to the sample range: ``[..., C]`` (this head's layout) or channel-major ``[..., C*T]``
        (the dense and ONNX samplers' flat layout, which run :meth:`update` and :meth:`finish` as is)."""
        if not hasattr(self, "sample_low"):
            return x.clamp(-1.0, 1.0)
        low, high = self.sample_low.to(x.dtype), self.sample_high.to(x.dtype)
        if x.shape[-1] != self.action_dim:
            if x.shape[-1] != self.action_dim * self.horizon:
                raise ValueError(f"clip: last axis {x.shape[-1]} is neither C={self.action_dim} nor C*T="
                                 f"{self.action_dim * self.horizon}")
            low, high = low.repeat_interleave(self.horizon), high.repeat_interleave(self.horizon)
        return torch.maximum(torch.minimum(x, high), low)

    def sample(
        self,
        cond: torch.Tensor,
        num_samples: int,
        noise: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Draw ``num_samples`` action sequences per condition row -> ``[B, S, T, C]`` (normalised)."""
        b = cond.shape[0]
        noise = sampling_noise(self, cond, num_samples, noise, generator)
        cond = cond.repeat_interleave(num_samples, dim=0)
        x = noise[0]
        for i, t in enumerate(self.sampling_times()):  # int steps give a long tensor, float times a float one
            x = self.update(self.net(x, torch.full((1,), t, device=cond.device), cond), i, x, noise)
        return self.finish(x).view(b, num_samples, self.horizon, self.action_dim)

    def sampling_times(self) -> list:
        raise NotImplementedError

    def update(self, out: torch.Tensor, i: int, x: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def finish(self, x: torch.Tensor) -> torch.Tensor:
        """Applied once after the last iteration (nothing by default)."""
        return x


class DDPMHead(IterativeHead):
    """Conditional DDPM over action sequences with epsilon prediction.

    The noise schedule comes from diffusers' ``DDPMScheduler`` (``squaredcos_cap_v2``, i.e. the cosine schedule
    of the paper, T = 10, sample clipping to [-1, 1]); the reverse step is re-implemented on tensors so that it
    batches, exports and accepts explicit noise. A test checks it equals ``DDPMScheduler.step``.
    """

    def __init__(
        self,
        action_dim: int,
        horizon: int,
        cond_dim: int,
        num_train_timesteps: int = 10,
        beta_schedule: str = "squaredcos_cap_v2",
        clip_sample: bool = True,
        down_dims: tuple[int, ...] = (64, 128, 256),
        kernel_size: int = 5,
        n_groups: int = 8,
        step_embed_dim: int = 256,
        cond_predict_scale: bool = True,
    ) -> None:
        super().__init__()
        from diffusers import DDPMScheduler

        self.scheduler_config = dict(
            num_train_timesteps=num_train_timesteps,
            beta_schedule=beta_schedule,
            clip_sample=clip_sample,
            prediction_type="epsilon",
        )
        sched = DDPMScheduler(**self.scheduler_config)
        self.action_dim, self.horizon, self.steps, self.clip_sample = action_dim, horizon, num_train_timesteps, clip_sample
        ac = sched.alphas_cumprod.float()
        self.register_buffer("alphas_cumprod", ac, persistent=False)
        self.net = ConditionalUnet1D(action_dim, cond_dim, step_embed_dim, down_dims, kernel_size, n_groups, cond_predict_scale)

    @property
    def noise_shape_steps(self) -> int:
        """Number of noise tensors one sampling run consumes (initial sample + one per stochastic step)."""
        return self.steps + 1

    def loss(self, cond: torch.Tensor, x0: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        """Epsilon-prediction loss (paper Eq. 1) over the entries with ``weight`` 1 (see :func:`masked_mse`)."""
        t = torch.randint(0, self.steps, (x0.shape[0],), device=x0.device)
        eps = torch.randn_like(x0)
        a = self.alphas_cumprod[t].view(-1, 1, 1)
        xt = a.sqrt() * x0 + (1 - a).sqrt() * eps
        return masked_mse(self.net(xt, t, cond), eps, weight)

    def step(self, eps: torch.Tensor, t: int, x: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """One DDPM reverse step ``x_t -> x_{t-1}`` (fixed-small variance, as diffusers' default)."""
        a_t = self.alphas_cumprod[t]
        a_prev = self.alphas_cumprod[t - 1] if t > 0 else torch.ones((), device=x.device)
        beta_t = 1 - a_t
        alpha_step = a_t / a_prev
        x0 = (x - beta_t.sqrt() * eps) / a_t.sqrt()
        if self.clip_sample:
            x0 = self.clip(x0)
        mean = (a_prev.sqrt() * (1 - alpha_step) / beta_t) * x0 + (alpha_step.sqrt() * (1 - a_prev) / beta_t) * x
        if t == 0:
            return mean
        var = ((1 - a_prev) / (1 - a_t) * (1 - alpha_step)).clamp_min(1e-20)
        return mean + var.sqrt() * noise

    def sampling_times(self) -> list[int]:
        """The diffusion step the U-Net sees at each iteration of :meth:`sample`."""
        return list(range(self.steps - 1, -1, -1))

    def update(self, out: torch.Tensor, i: int, x: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Iteration ``i``'s update from the U-Net output (elementwise: any layout of ``x`` works)."""
        return self.step(out, self.sampling_times()[i], x, noise[i + 1])



class FlowMatchingHead(IterativeHead):
    """Conditional flow matching (FlowNav): learn the velocity from noise to data, integrate with Euler steps."""

    def __init__(
        self,
        action_dim: int,
        horizon: int,
        cond_dim: int,
        num_integration_steps: int = 10,
        time_scale: float = 100.0,
        down_dims: tuple[int, ...] = (64, 128, 256),
        kernel_size: int = 5,
        n_groups: int = 8,
        step_embed_dim: int = 256,
        cond_predict_scale: bool = True,
    ) -> None:
        super().__init__()
        self.action_dim, self.horizon, self.steps, self.time_scale = action_dim, horizon, num_integration_steps, time_scale
        self.net = ConditionalUnet1D(action_dim, cond_dim, step_embed_dim, down_dims, kernel_size, n_groups, cond_predict_scale)

    @property
    def noise_shape_steps(self) -> int:
        return 1

    def loss(self, cond: torch.Tensor, x1: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        x0 = torch.randn_like(x1)
        t = torch.rand(x1.shape[0], device=x1.device)
        xt = (1 - t.view(-1, 1, 1)) * x0 + t.view(-1, 1, 1) * x1
        return masked_mse(self.net(xt, t * self.time_scale, cond), x1 - x0, weight)

    def sampling_times(self) -> list[float]:
        """The (scaled) time the U-Net sees at each Euler step of :meth:`sample`."""
        return [i * (1.0 / self.steps) * self.time_scale for i in range(self.steps)]

    def update(self, out: torch.Tensor, i: int, x: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """One Euler step along the predicted velocity (elementwise: any layout of ``x`` works)."""
        return x + (1.0 / self.steps) * out

    def finish(self, x: torch.Tensor) -> torch.Tensor:
        """Clip the integrated sample to the normalised action range."""
        return self.clip(x)
