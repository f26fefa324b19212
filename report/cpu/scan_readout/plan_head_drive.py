"""Diagnostic, not a policy: does a run's training-only plan head drive? The EMA policy's ``head.sample`` is
replaced by the plan head's regression of the fused context (every candidate the same, the dense sampler
off), then the Table I exploration conditions are driven at the cpu eval scale, as every row.

    MUJOCO_GL=egl python report/cpu/scan_readout/plan_head_drive.py RUN_DIR OUT_DIR
"""
import json
import sys
from pathlib import Path

import torch
from torch import nn


class PlanHeadSampler(nn.Module):
    def __init__(self, plan, T, C):
        super().__init__()
        self.plan, self.T, self.C = plan, T, C

    def forward(self, context, n, noise=None, generator=None):
        with torch.no_grad():
            z = self.plan(context).view(-1, 1, self.T, self.C)
        return z.expand(-1, n, -1, -1).contiguous()


if __name__ == "__main__":
    from omegaconf import OmegaConf

    from mammoth.evaluation.closed_loop import evaluate_condition
    from mammoth.evaluation.tables import SCALES, _eval_kwargs, _worlds, table_specs
    from mammoth.navigation.config import load_navigation_config
    from mammoth.training.module import MammothModule

    run, out_root = Path(sys.argv[1]), Path(sys.argv[2])
    module = MammothModule.load_from_checkpoint(str(run / "checkpoints" / "last.ckpt"), map_location="cpu", weights_only=False)
    policy = module.eval_policy.eval()
    object.__setattr__(policy.head, "sample", PlanHeadSampler(module.plan_head.eval(), policy.horizon, policy.codec.dim))
    nav_cfg = OmegaConf.to_container(load_navigation_config(), resolve=True)
    nav_cfg["inference"]["dense_head"] = False
    ev = {**SCALES["cpu"]["eval"], "workers": 2, "progress": False}
    for label, cond in table_specs()["table1"].conditions:
        if cond.task != "explore":
            continue
        s = evaluate_condition(policy, nav_cfg, cond, out_root / cond.key, worlds=_worlds(ev), **_eval_kwargs(ev),
                               meta={"experiment": "plan_head", "table": "table1", "scale": "cpu", "checkpoint": str(run)})
        print(json.dumps({k: s.get(k) for k in ("condition_key", "CR", "CR_ci", "collisions", "collision_sites", "UB",
                                                 "distance_per_minute", "autonomous_minutes")}), flush=True)
