"""ONNX and torch.export of the policy step: round trips through disk, the ONNX Runtime backend in the Navigator.

One capture (``export_programs``) of a tiny policy serves every test: RGB + LiDAR + velocity, a 3-step DDPM
head and 6 experts top-2, so that the exporter's work (it traces the unrolled sampler) stays in seconds.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mammoth.navigation import onnx_backend as ob
from mammoth.navigation.export import TracedBackend
from mammoth.navigation.navigator import Navigator

from .conftest import feed, small_policy

pytest.importorskip("onnxruntime")  # a dependency of the dev install (pyproject `onnx` extra)

TOL = 1e-4  # metres (trajectories) and cost units, as the TorchScript export's round trip


@pytest.fixture(scope="module")
def tiny():
    return small_policy(["model.head.num_train_timesteps=3", "model.modalities=[rgb,lidar,velocity]",
                         "model.fusion.num_experts=6", "model.fusion.top_k=2"])[0]


@pytest.fixture(scope="module")
def captured(tiny):
    return ob.export_programs(tiny, num_samples=8)


@pytest.fixture(scope="module")
def onnx_folder(tiny, captured, tmp_path_factory):
    models, manifest = ob.onnx_models(tiny, num_samples=8, programs=captured)
    out = tmp_path_factory.mktemp("onnx")
    for name, blob in models.items():
        (out / f"{name}.onnx").write_bytes(blob)
    (out / "manifest.json").write_text(json.dumps(manifest))
    return out


def _round_trip(policy, backend, nav_cfg, steps: int = 4) -> None:
    """Same sensor data and noise: the backend's step equals ``policy.predict`` on the Navigator's context."""
    nav = Navigator(backend, nav_cfg)
    rng = np.random.default_rng(4)
    nav.set_goal(rng.integers(0, 256, (80, 80, 3), dtype=np.uint8))
    for s in range(steps):
        feed(nav, 0.25 * s, rng, skip=("lidar",) if s == 2 else ())
        noise = torch.randn(nav.noise_shape(), generator=torch.Generator().manual_seed(s))
        out = nav.step(0.25 * s, noise=noise)
        batch, keep, goal_keep = nav.context_batch()
        ref = policy.predict(batch, keep, goal_keep, num_samples=8, noise=noise)
        assert not out.safe_stop
        assert np.abs(out.trajectories - ref.trajectories[0].numpy()).max() <= TOL
        assert np.abs(out.costs - ref.costs[0].numpy()).max() <= TOL
        assert out.chosen_index == int(ref.chosen_index[0])
        assert abs(out.distance - float(ref.distance[0])) <= 1e-3
    nav.close()


def test_onnx_round_trip_same_trajectories(tiny, onnx_folder, nav_cfg):
    """ONNX files loaded from disk into ONNX Runtime give policy.predict's trajectories (1e-4 m)."""
    backend = ob.OnnxBackend.load(onnx_folder, dict(nav_cfg.inference))
    assert backend.manifest["format"] == ob.ONNX_FORMAT
    assert {"enc_rgb", "enc_lidar", "enc_velocity", "goal", "fuse", "sample", "distance"} <= set(backend.m)
    _round_trip(tiny, backend, nav_cfg)


def test_exported_program_round_trip(tiny, captured, nav_cfg, tmp_path):
    """torch.export programs saved with torch.export.save and loaded back give the same trajectories."""
    programs, manifest, _ = captured
    for name, ep in programs.items():
        torch.export.save(ep, str(tmp_path / f"{name}.pt2"))
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    backend = ob.load_backend(tmp_path)
    assert isinstance(backend, ob.ExportedProgramBackend)
    _round_trip(tiny, backend, nav_cfg, steps=3)


def test_onnx_dynamic_sizes_and_empty_scan(tiny, onnx_folder):
    """Run-time sizes the graphs must carry: 1 and many LiDAR points, a scan with no point in range, fusion
    and distance at batch 1 and 3 with random masks, 1 and 3 goal images."""
    b = ob.OnnxBackend.load(onnx_folder)
    lidar = tiny.encoders["lidar"]
    rng = np.random.default_rng(1)
    pts = torch.from_numpy(np.stack([rng.uniform(-5, 30, 4000), rng.uniform(-20, 20, 4000), rng.uniform(-3, 3, 4000),
                                     rng.uniform(0, 1, 4000)], 1).astype(np.float32))
    pts[0, 1] = float("nan")
    with torch.no_grad():
        for p in (pts, pts[1:2], torch.tensor([[100.0, 0.0, 0.0, 1.0], [1.0, 0.0, 9.0, 1.0]])):
            ref = lidar(p, torch.zeros(p.shape[0], dtype=torch.long), 1)[0]
            assert torch.allclose(b.m["enc_lidar"](p)[0], ref, atol=1e-5)  # the graph itself, no shortcut
        n, k, d = len(tiny.modalities), tiny.context, tiny.embed_dim
        g = torch.Generator().manual_seed(0)
        for batch in (1, 3):
            tokens, keep = torch.randn(batch, n, k, d, generator=g), torch.rand(batch, n, k, generator=g) > 0.4
            goal, gk = torch.randn(batch, d, generator=g), torch.rand(batch, generator=g) > 0.3
            t, v = tiny.assemble([tokens[:, i] * keep[:, i, :, None] for i in range(n)], goal * gk[:, None], keep, gk)
            ref = tiny.fusion(t, v, tiny.router_ids).context
            got = b.fuse(tokens * keep[..., None], keep, goal * gk[:, None], gk)
            assert torch.allclose(got, ref, atol=1e-5)
            assert torch.allclose(b.distance(ref), tiny.distance_head(ref).squeeze(-1), atol=1e-5)
        cur = torch.from_numpy(rng.integers(0, 256, (3, 96, 96), dtype=np.uint8))
        goals = torch.from_numpy(rng.integers(0, 256, (3, 3, 96, 96), dtype=np.uint8))
        for count, ckeep in ((1, True), (3, False)):
            ones = torch.ones(count, dtype=torch.bool)
            ref = tiny.encode_goal(cur[None].expand(count, -1, -1, -1), goals[:count], ones & ckeep, ones)
            assert torch.allclose(b.encode_goals(cur, goals[:count], ckeep), ref, atol=1e-4)


def test_navigator_selects_the_onnx_backend(tiny, onnx_folder, nav_cfg, monkeypatch):
    """``inference.backend=onnx`` builds an OnnxBackend from the policy (the export itself is the fixture's,
    handed over instead of exporting a second time): ``onnx_threads`` for fuse/sample/distance, encoder
    sessions single-threaded under encoder threads."""
    models = {p.stem: p.read_bytes() for p in onnx_folder.glob("*.onnx")}
    manifest = json.loads((onnx_folder / "manifest.json").read_text())
    calls = []

    def fake_models(policy, num_samples, image_size, programs=None):
        calls.append((policy, num_samples, image_size))
        return models, manifest

    monkeypatch.setattr(ob, "onnx_models", fake_models)
    cfg = {**dict(nav_cfg), "inference": {**dict(nav_cfg.inference), "backend": "onnx", "onnx_threads": 2,
                                          "encoder_threads": 2}}
    nav = Navigator(tiny, cfg)
    assert isinstance(nav.backend, ob.OnnxBackend) and calls == [(tiny, 8, 96)]
    assert nav.backend.m["enc_rgb"].session.get_session_options().intra_op_num_threads == 1
    assert nav.backend.m["fuse"].session.get_session_options().intra_op_num_threads == 2
    rng = np.random.default_rng(0)
    for s in range(3):
        feed(nav, 0.25 * s, rng)
        out = nav.step(0.25 * s)
        assert not out.safe_stop and np.isfinite(out.trajectories).all() and out.trajectories.shape == (8, 8, 2)
    nav.close()
    with pytest.raises(ValueError, match="traced"):
        Navigator(tiny, {**cfg, "inference": {**cfg["inference"], "mixed_bf16": True}})
    with pytest.raises(ValueError, match="inference.backend"):
        Navigator(tiny, {**cfg, "inference": {**cfg["inference"], "backend": "tensorrt"}})


def test_export_cli_writes_a_folder_every_loader_runs(tiny, onnx_folder, tmp_path, monkeypatch, capsys):
    """``mammoth-export CKPT OUT --format onnx`` writes the components and manifest; ``TracedBackend.load``
    (what mammoth-replay and mammoth-ros2 call on a folder) hands it to the ONNX Runtime backend."""
    from mammoth.navigation import export

    models = {p.stem: p.read_bytes() for p in onnx_folder.glob("*.onnx")}
    manifest = json.loads((onnx_folder / "manifest.json").read_text())
    monkeypatch.setattr("mammoth.training.module.load_eval_policy", lambda path: tiny)
    monkeypatch.setattr(ob, "onnx_models", lambda policy, num_samples, image_size: (models, manifest))
    assert export.main(["model.ckpt", str(tmp_path / "out"), "--format", "onnx"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["format"] == "onnx" and "sample.onnx" in printed["files"] and "manifest.json" in printed["files"]
    assert isinstance(TracedBackend.load(tmp_path / "out"), ob.OnnxBackend)
    with pytest.raises(SystemExit):
        export.main(["model.ckpt", str(tmp_path / "x"), "--format", "onnx", "--mixed-bf16"])


@pytest.mark.parametrize("standardise", [False, True], ids=["unit_range", "standardised"])
def test_dense_sampler_clips_like_the_head(standardise):
    """The dense sampler runs the head's update on a channel-major layout: a standardised head's
    per-channel sample range must apply there too, giving the head's own samples."""
    from mammoth.models.heads.dense_sampler import DenseSampler

    policy = small_policy([])[0]
    if standardise:
        policy.head.set_sample_range([-4.0, -4.0, -1.0], [2.0, 4.0, 1.0])
    g = torch.Generator().manual_seed(0)
    ctx = torch.randn(2, policy.embed_dim, generator=g)
    noise = 3.0 * torch.randn(policy.head.noise_shape_steps, 2 * 8, policy.horizon, policy.codec.dim, generator=g)
    with torch.no_grad():
        dense = DenseSampler(policy.head, policy.horizon)(ctx, noise)
        own = policy.head.sample(ctx, 8, noise=noise)
    assert (dense - own).abs().max() <= 1e-4


@pytest.mark.parametrize("extra", [[], ["experiment=nomad"], ["experiment=flownav"]],
                         ids=["ddpm_film_scale", "nomad_film_bias_only", "flow_matching"])
def test_flat_sampler_equals_the_dense_sampler(extra):
    """The ONNX layout of the sampling loop (flat FiLM and GroupNorm, Mish without Softplus) computes the
    DenseSampler's function for every head the policies use."""
    from mammoth.models.heads.dense_sampler import DenseSampler

    policy = small_policy(extra)[0]
    dense = DenseSampler(policy.head, policy.horizon)
    g = torch.Generator().manual_seed(0)
    ctx = torch.randn(2, policy.embed_dim, generator=g)
    noise = torch.randn(policy.head.noise_shape_steps, 2 * 8, policy.horizon, policy.codec.dim, generator=g)
    with torch.no_grad():
        assert (ob.FlatSampler(dense)(ctx, noise) - dense(ctx, noise)).abs().max() <= 1e-5


def test_mish_without_softplus_is_mish():
    x = torch.cat([torch.linspace(-100.0, 100.0, 200_001), torch.tensor([-1e30, -88.0, 19.999, 20.0, 20.001, 1e30])])
    assert (ob.mish(x) - torch.nn.functional.mish(x)).abs().max() <= 2e-6
    assert torch.isfinite(ob.mish(x)).all()


def test_onnx_consensus_ranking_chooses_as_the_policy(nav_cfg, tmp_path):
    """model.ranking=consensus is part of the exported graph: ONNX Runtime chooses the policy's candidate."""
    policy = small_policy(["model.head.num_train_timesteps=3", "model.modalities=[rgb,lidar,velocity]",
                           "model.fusion.num_experts=6", "model.fusion.top_k=2", "model.ranking=consensus"])[0]
    assert policy.ranking == "consensus"
    models, manifest = ob.onnx_models(policy, num_samples=8)
    for name, blob in models.items():
        (tmp_path / f"{name}.onnx").write_bytes(blob)
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    _round_trip(policy, ob.OnnxBackend.load(tmp_path, dict(nav_cfg.inference)), nav_cfg, steps=2)
