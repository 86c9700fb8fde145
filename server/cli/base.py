"""What the ``navtiles`` commands share: the settings their flags override, and the progress bar."""

from __future__ import annotations

import argparse

from tqdm import tqdm

from server.settings import Settings


class Bar:
    """A tqdm bar fed with ``progress(stage, fraction)`` calls; silent when ``enabled`` is False."""

    def __init__(self, desc: str, enabled: bool = True):
        self.bar = tqdm(total=1000, desc=desc, unit="‰", disable=not enabled, leave=True,
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining}")
        self.done = 0

    def __call__(self, stage: str, fraction: float) -> None:
        target = int(round(1000 * min(max(fraction, 0.0), 1.0)))
        self.bar.set_description_str(stage)
        if target > self.done:
            self.bar.update(target - self.done)
            self.done = target

    def fraction(self, stage: str):
        return lambda f: self(stage, f)

    def close(self) -> None:
        self.bar.close()


def settings_from(args: argparse.Namespace) -> Settings:
    """The settings (environment, defaults) with the command's ``--data-dir``, ``--host``, ``--port``,
    ``--workers`` and ``--demo`` flags, where given, taking precedence."""
    overrides = {}
    for name in ("data_dir", "host", "port", "workers"):
        value = getattr(args, name, None)
        if value is not None:
            overrides[name] = value
    if getattr(args, "demo", False):
        overrides["demo"] = True
    return Settings(**overrides)
