"""Progress for long runs: a tqdm bar on a terminal, plain periodic lines elsewhere (CI)."""

from __future__ import annotations

import sys
import time
from tqdm import tqdm


class Progress:
    def __init__(self, total: int, initial: int = 0, mode: str = "auto", desc: str = "train"):
        if mode == "auto":
            mode = "bar" if sys.stderr.isatty() else "log"
        self.mode = mode
        self.total = total
        self.desc = desc
        self._bar = None
        if mode == "bar":

            self._bar = tqdm(total=total, initial=initial, desc=desc, unit="step",
                             dynamic_ncols=True, smoothing=0.05)

    def update(self, n: int = 1) -> None:
        if self._bar is not None:
            self._bar.update(n)

    def report(self, step: int, info: dict[str, float]) -> None:
        text = " ".join(f"{k}={v:.4g}" for k, v in info.items())
        if self._bar is not None:
            self._bar.set_postfix_str(text, refresh=False)
        elif self.mode == "log":
            stamp = time.strftime("%H:%M:%S")
            print(f"[{stamp}] {self.desc} step {step}/{self.total} {text}", flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
