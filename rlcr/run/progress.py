"""Progress bars for `rlcr run`: one tqdm bar per pipeline stage, fed by a run's `Progress` calls."""

from __future__ import annotations

import sys

from tqdm import tqdm


class StageBars:
    """One tqdm bar per pipeline stage, fed by `progress(stage, done, total)` calls."""

    def __init__(self, enabled: bool = True):
        self.enabled, self.stage, self.bar = enabled, None, None

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        if stage != self.stage:
            self.close()
            # off a terminal (CI logs, pipes) a bar line every few seconds is enough
            self.stage = stage
            self.bar = tqdm(total=total, desc=f"{stage:<12}", unit="", leave=True, dynamic_ncols=True,
                            mininterval=0.1 if sys.stderr.isatty() else 10)
        self.bar.update(min(done + (1 if stage == "closed loop" else 0), total) - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
