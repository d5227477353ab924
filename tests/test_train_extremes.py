"""Training at the edges of its settings: a huge shrinkage, and the BLAS thread count.

Each runs in a fresh process: the shrinkage case used to loop for ever, and the thread count of
OpenBLAS is read when numpy loads.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _python(code: str, *args: str, env: dict[str, str] | None = None,
            timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          check=False, timeout=timeout,
                          env={**os.environ, "PYTHONPATH": str(REPO), **(env or {})})


@pytest.mark.slow
def test_a_huge_shrinkage_ends_the_free_run_fit(short_dir: Path, tmp_path: Path) -> None:
    """--ridge 1e300 puts 1e300 on the diagonal: the damping bound overflowed to inf, and the
    Levenberg-Marquardt loop raised mu to inf without end. Now the fit stops and the model is
    written (kept at its start)."""
    out = tmp_path / "m.json"
    try:
        proc = _python("import sys; from ebs_surrogate.cli import main; "
                       "sys.exit(main(sys.argv[1:]))",
                       "train", "--data", str(short_dir / "train.csv"), "--inputs", "plunger_cmd",
                       "--outputs", "actuator_pressure", "--output-lags", "1", "--max-iter", "2",
                       "--sim-max-iter", "1", "--ridge", "1e300", "--out", str(out),
                       timeout=60.0)
    except subprocess.TimeoutExpired:
        pytest.fail("train --ridge 1e300 did not end within 60 s")
    assert proc.returncode == 0, proc.stderr
    assert out.is_file()
    assert "kept iteration 0" in proc.stdout


_GAIN = """
import sys
from ebs_surrogate.data import read_csv
from ebs_surrogate.identification.regressors import plunger_gain
print(repr(plunger_gain([read_csv(p) for p in sys.argv[1:]])))
"""


@pytest.mark.slow
def test_the_plunger_gain_does_not_depend_on_the_blas_thread_count(reference_dir: Path) -> None:
    """A threaded dot product sums in an order set by the thread count: the gain scales the
    servo-error term, so every parameter of the actuator model moved in the 7th digit and the
    model file was not the same on machines with other core counts."""
    files = [str(reference_dir / "train.csv"), str(reference_dir / "steps.csv")]
    gains = set()
    for threads in ("1", "2", "3"):
        proc = _python(_GAIN, *files, env={"OPENBLAS_NUM_THREADS": threads,
                                           "OMP_NUM_THREADS": threads})
        assert proc.returncode == 0, proc.stderr
        gains.add(proc.stdout.strip())
    assert len(gains) == 1, gains
