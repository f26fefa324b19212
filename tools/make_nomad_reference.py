"""Build the authors' NoMaD from a fetched copy of their code and save a reference fixture for mammoth's test.

The fixture holds the randomly initialised state dict of their ``NoMaD(vision_encoder, noise_pred_net,
dist_pred_net)`` (built as their ``train.py`` does with ``config/nomad.yaml``), a few inputs and what their
model gives for them: the fused observation/goal context, distances, noise predictions and the trajectories
their deployment loop samples with diffusers' ``DDPMScheduler`` from a seeded generator, plus that noise
written out step by step. ``tests/framework/test_nomad_reference.py`` loads it into ``experiment=nomad``.

Nothing of the authors' code is copied into mammoth: it is imported from the fetched copies given here.
Their code needs ``efficientnet_pytorch`` and ``einops``, which mammoth does not; install them apart, e.g.
``pip install --target /work/ref/site efficientnet_pytorch einops``, and name that folder with ``--site``.

    python tools/make_nomad_reference.py --visualnav /work/ref/visualnav-transformer \\
        --diffusion-policy /work/ref/diffusion_policy --site /work/ref/site

The file (~75 MB, not committed) goes to ``$MAMMOTH_NOMAD_REF/nomad_reference.pt``
(default ``~/.cache/mammoth/nomad_ref``), where the test looks for it.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

DEFAULT_DIR = Path(os.environ.get("MAMMOTH_NOMAD_REF", Path.home() / ".cache" / "mammoth" / "nomad_ref"))
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def _commit(path: Path) -> str:
    """The git commit of a fetched copy, or what the caller wrote in a COMMIT file, or 'unknown'."""
    marker = path / "COMMIT"
    if marker.is_file():
        return marker.read_text().strip()
    try:
        return subprocess.run(["git", "-C", str(path), "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--visualnav", type=Path, required=True, help="fetched robodhruv/visualnav-transformer")
    ap.add_argument("--diffusion-policy", type=Path, required=True, help="fetched real-stanford/diffusion_policy")
    ap.add_argument("--site", type=Path, default=None, help="folder holding efficientnet_pytorch and einops")
    ap.add_argument("--out", type=Path, default=DEFAULT_DIR / "nomad_reference.pt")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--num-samples", type=int, default=4)
    args = ap.parse_args(argv)
    for p in (args.visualnav / "train", args.diffusion_policy):
        if not p.is_dir():
            raise SystemExit(f"{p} does not exist: fetch the authors' repositories first")
    sys.path[:0] = [str(args.visualnav / "train"), str(args.diffusion_policy)] + ([str(args.site)] if args.site else [])

    import torch
    from diffusers.schedulers.scheduling_ddpm import DDPMScheduler
    from diffusion_policy.model.diffusion.conditional_unet1d import ConditionalUnet1D
    from vint_train.models.nomad.nomad import DenseNetwork, NoMaD
    from vint_train.models.nomad.nomad_vint import NoMaD_ViNT, replace_bn_with_gn

    # config/nomad.yaml: encoding_size 256, context_size 3, 4 heads, 4 layers, ff x4, down_dims [64, 128, 256],
    # cond_predict_scale False, 10 diffusion iterations, 8 waypoints of (x, y)
    torch.manual_seed(args.seed)
    vision = replace_bn_with_gn(NoMaD_ViNT(obs_encoding_size=256, context_size=3, mha_num_attention_heads=4,
                                           mha_num_attention_layers=4, mha_ff_dim_factor=4))
    unet = ConditionalUnet1D(input_dim=2, global_cond_dim=256, down_dims=[64, 128, 256], cond_predict_scale=False)
    model = NoMaD(vision_encoder=vision, noise_pred_net=unet, dist_pred_net=DenseNetwork(embedding_dim=256)).eval()
    scheduler = DDPMScheduler(num_train_timesteps=10, beta_schedule="squaredcos_cap_v2", clip_sample=True,
                              prediction_type="epsilon")

    g = torch.Generator().manual_seed(args.seed + 1)
    b, k, horizon, s = 2, 4, 8, args.num_samples
    obs_u8 = torch.randint(0, 256, (b, k, 3, 96, 96), generator=g, dtype=torch.uint8)
    goal_u8 = torch.randint(0, 256, (b, 3, 96, 96), generator=g, dtype=torch.uint8)
    goal_mask = torch.tensor([0, 1])  # NoMaD's convention: 1 = goal masked (exploration)
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)

    def normalise(u8: torch.Tensor) -> torch.Tensor:
        return (u8.float() / 255.0 - mean) / std  # their transform: ToTensor + ImageNet Normalize

    obs_img = torch.cat([normalise(obs_u8[:, i]) for i in range(k)], dim=1)  # oldest first, current last
    sample = torch.randn(b, horizon, 2, generator=g)
    timestep = torch.tensor([3, 7])

    with torch.no_grad():
        context = model("vision_encoder", obs_img=obs_img, goal_img=normalise(goal_u8), input_goal_mask=goal_mask)
        distance = model("dist_pred_net", obsgoal_cond=context).squeeze(-1)
        noise_pred = model("noise_pred_net", sample=sample, timestep=timestep, global_cond=context)
        # their deployment loop (navigate.py / explore.py), every sample of every observation in one batch
        cond = context.repeat_interleave(s, dim=0)
        seed = args.seed + 2
        gen = torch.Generator().manual_seed(seed)
        x = torch.randn((b * s, horizon, 2), generator=gen)
        scheduler.set_timesteps(10)
        for t in scheduler.timesteps:
            eps = model("noise_pred_net", sample=x, timestep=t, global_cond=cond)
            x = scheduler.step(model_output=eps, timestep=t, sample=x, generator=gen).prev_sample
        # the same draws as mammoth's noise tensor: the start, then one per step with t > 0 (t = 0 draws none)
        replay = torch.Generator().manual_seed(seed)
        noise = torch.zeros(11, b * s, horizon, 2)
        for i in range(10):
            noise[i] = torch.randn((b * s, horizon, 2), generator=replay)

    fixture = {
        "state_dict": model.state_dict(), "obs": obs_u8, "goal": goal_u8, "goal_mask": goal_mask,
        "context": context, "distance": distance, "sample": sample, "timestep": timestep, "noise_pred": noise_pred,
        "noise": noise, "trajectories": x.view(b, s, horizon, 2), "num_samples": s,
        "source": {"visualnav-transformer": _commit(args.visualnav), "diffusion_policy": _commit(args.diffusion_policy),
                   "torch": torch.__version__},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    torch.save(fixture, tmp)
    tmp.replace(args.out)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB, {sum(v.numel() for v in model.state_dict().values())} "
          f"values)")
    return args.out


if __name__ == "__main__":
    main()
