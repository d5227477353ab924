"""Data files as real logs look: found by an audit of the data path (``generate``, ``train``,
``predict``, ``evaluate`` and the ``csv`` scenarios) with measurement exports."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ebs_surrogate.data import read_csv, rounded_step


def _jittered(n: int, hz: float, jitter: float, seed: int) -> np.ndarray:
    """Stamps ``k / hz`` of a logger whose clock jitters by ``jitter`` samples (uniform)."""
    k = np.arange(n)
    return (k + np.random.default_rng(seed).uniform(-jitter, jitter, n)) / hz


@pytest.mark.parametrize("fmt", ["%.9f", "%r"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jittered_stamps_of_a_1khz_logger_give_its_sample_time(tmp_path: Path, fmt: str,
                                                               seed: int) -> None:
    """A 1 kHz log whose stamps (9 decimals, or full precision) jitter by 0.2 % of a sample,
    within the 1 % the reader accepts, is 1 kHz.  The median step is one noisy step: it gave
    0.000999991 s on one record and 0.001 on the next, so two records of one logger were
    refused together and a model trained on one refused the other."""
    rows = [f"{fmt % float(t)},{np.sin(t):.9g}"
            for t in _jittered(20_001, 1000.0, 0.002, seed)]
    path = tmp_path / "log.csv"
    path.write_text("time,pedal_travel\n" + "\n".join(rows) + "\n")
    assert read_csv(path).sample_time == 0.001


@pytest.mark.parametrize("hz", [30.0, 750.0])
def test_jittered_stamps_of_a_whole_number_of_hertz(hz: float) -> None:
    assert rounded_step(_jittered(20_001, hz, 0.002, 0)) == 1.0 / hz


@pytest.mark.parametrize("hz", [1000.3, 999.5])
def test_jittered_stamps_of_an_off_nominal_clock_keep_its_rate(hz: float) -> None:
    """The least-squares step is snapped only within its uncertainty: a clock at 1000.3 Hz
    stays at 1000.3 Hz (to 1e-6), it is not taken for 1 kHz."""
    step = rounded_step(_jittered(20_001, hz, 0.002, 0))
    assert step == pytest.approx(1.0 / hz, rel=1e-8)
    assert step != 0.001
