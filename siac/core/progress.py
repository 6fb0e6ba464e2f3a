"""Progress output for long runs: a tqdm bar with the numbers a user watches, and optional TensorBoard."""

from __future__ import annotations

import sys
from typing import Any

from tqdm.auto import tqdm


class ProgressBar:
    """Env steps with steps/s and ETA (tqdm's), plus the last evaluation return, lambda and alpha."""

    def __init__(self, total: int, initial: int, enabled: bool, desc: str = "train"):
        self.bar = tqdm(total=total, initial=initial, unit="step", desc=desc, disable=not enabled,
                        dynamic_ncols=True, file=sys.stderr, mininterval=1.0, smoothing=0.05)

    def advance(self, steps: int) -> None:
        self.bar.update(steps)

    def show(self, **fields: Any) -> None:
        self.bar.set_postfix({k: v for k, v in fields.items() if v is not None}, refresh=False)

    def write(self, message: str) -> None:
        self.bar.write(message, file=sys.stderr)

    def close(self) -> None:
        self.bar.close()


class TensorBoardLog:
    """Scalars to TensorBoard when asked for and installed; a clear message otherwise."""

    def __init__(self, log_dir: str | None):
        self.writer = None
        if log_dir is None:
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as exc:  # tensorboard is an optional dependency
            from .errors import ConfigError

            raise ConfigError("--tensorboard needs the tensorboard package: pip install tensorboard") from exc
        self.writer = SummaryWriter(log_dir)

    def scalars(self, step: int, values: dict[str, float], prefix: str) -> None:
        if self.writer is None:
            return
        for key, value in values.items():
            if isinstance(value, (int, float)):
                self.writer.add_scalar(f"{prefix}/{key}", value, step)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
