"""A test-only callback that signals its own training process at a given step (a real, uncatchable kill)."""

import os
import signal

import lightning as L


class SignalAtStep(L.Callback):
    """Send ``signal_name`` when ``global_step == step``, at the start or the end of that batch."""

    def __init__(self, step: int, signal_name: str = "SIGKILL", at: str = "end") -> None:
        self.step, self.sig, self.at = int(step), getattr(signal, signal_name), at

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if self.at == "start" and trainer.global_step == self.step:
            os.kill(os.getpid(), self.sig)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if self.at == "end" and trainer.global_step == self.step:
            os.kill(os.getpid(), self.sig)
