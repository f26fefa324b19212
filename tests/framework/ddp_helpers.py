"""Test-only callback for the DDP test: a non-finite loss on one rank only."""

import lightning as L


class NonFiniteOnRank(L.Callback):
    """Put a NaN into one waypoint of the batch of ``rank`` at ``step`` (its loss becomes NaN, the others' not)."""

    def __init__(self, step: int, rank: int) -> None:
        self.step, self.rank = int(step), int(rank)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.step and trainer.global_rank == self.rank:
            batch["waypoints"][0, 0, 0] = float("nan")


class SaveInitialWeights(L.Callback):
    """Save the policy's weights before the first step (rank 0), to measure how far training moved them."""

    def __init__(self, path: str) -> None:
        self.path = path

    def on_train_start(self, trainer, pl_module):
        if trainer.is_global_zero:
            import torch

            torch.save({"state_dict": {f"policy.{k}": v.clone() for k, v in pl_module.policy.state_dict().items()}},
                       self.path)
