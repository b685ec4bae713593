"""The unit tests' preset: four source and four target scans, a 256-column range image of 4 channels,
four steps. Modules change what they need with ``dataclasses.replace(TINY, ...)``."""

from __future__ import annotations

from stfbench.engine import presets

TINY = presets.Preset("tiny", "unit tests", 4, 4, 1, batch_size=2, iterations=4, checkpoint_every=4,
                      backbone_params={"width": 256, "channels": 4})  # fmt: skip
