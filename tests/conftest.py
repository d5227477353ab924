"""Shared pytest fixtures."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from ebs_surrogate.data import Dataset


@pytest.fixture
def ramp_dataset() -> Dataset:
    """200 samples at 1 kHz of two known signals (linear and sine), with units."""
    time = np.arange(200) / 1000.0
    signals = {"pedal_travel": 10.0 * time + 1.0, "mc_pressure": 50.0 * np.sin(20.0 * time)}
    return Dataset(time, signals, {"pedal_travel": "mm", "mc_pressure": "bar"}, "ramp.csv")


@pytest.fixture
def write_text(tmp_path: Path) -> Callable[[str, str], Path]:
    """Write text to a file in ``tmp_path`` and return its path: ``write_text(name, text)``."""

    def _write(name: str, text: str) -> Path:
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        return path

    return _write
