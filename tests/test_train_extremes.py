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


def test_the_rule_grid_is_np_indices_order_for_any_number_of_terms() -> None:
    """``np.indices`` takes at most 63 terms (an array of d + 1 dimensions); the grid does not
    depend on it, and orders the rules as it did (the last term's MF the fastest)."""
    import numpy as np

    from ebs_surrogate.runtime.canfis import rule_grid

    for n_mfs in ((2, 3, 4), (1,), (4, 4), (2, 1, 3, 1, 2)):
        np.testing.assert_array_equal(rule_grid(n_mfs), np.indices(n_mfs).reshape(len(n_mfs), -1))
    wide = (1,) * 40 + (2,) + (1,) * 28 + (3,)
    grid = rule_grid(wide)
    assert grid.shape == (70, 6)
    np.testing.assert_array_equal(grid[40], [0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(grid[69], [0, 1, 2, 0, 1, 2])


def test_a_model_of_seventy_terms_trains_predicts_and_generates_c(tmp_path: Path) -> None:
    """70 input columns and one output lag: `train` ended in a ValueError traceback (`maximum
    supported dimension for an ndarray is currently 64, found 72`), and so did the native
    export of such a model."""
    import numpy as np

    from ebs_surrogate.cli import main
    from ebs_surrogate.fmu.native_codegen import generate_model_sources
    from ebs_surrogate.identification.modelfile import load_model

    rng = np.random.default_rng(0)
    n, m = 600, 70
    u = rng.normal(size=(n, m))
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.8 * y[k - 1] + 0.1 * u[k - 1, :5].sum() + 0.05 * np.tanh(u[k - 1, 5])
    names = [f"u{i}" for i in range(m)]
    data = tmp_path / "wide.csv"
    np.savetxt(data, np.column_stack([np.arange(n) * 1e-3, u, y]), delimiter=",",
               header=",".join(["time", *names, "y"]), comments="", fmt="%.9g")
    model = tmp_path / "wide.json"
    mfs = ",".join(["2"] + ["1"] * m)  # two rules: the output's own lag gets two MFs
    assert main(["train", "--data", str(data), "--inputs", ",".join(names), "--outputs", "y",
                 "--output-lags", "1", "--mfs", mfs, "--focus", "prediction",
                 "--out", str(model)]) == 0
    fitted = load_model(model)
    assert len(fitted.structure.terms) == m + 1 and fitted.params.n_rules == 2
    assert main(["predict", str(model), str(data), "--out", str(tmp_path / "p.csv")]) == 0
    header = generate_model_sources(fitted, identifier="wide", guid="{0}")["ebs_model.h"]
    assert "#define EBS_NX 71 " in header and "#define EBS_NR 2 " in header


def test_a_term_gain_that_overflows_on_the_data_is_refused_in_one_line(
        short_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A gain of 1e307 is finite, but times a pressure of 10 bar it is not: `train` ended in a
    ValueError traceback from the histogram of the term's coverage."""
    from ebs_surrogate.cli import main

    out = tmp_path / "t.json"
    assert main(["train", "--data", str(short_dir / "train.csv"), "--inputs", "plunger_cmd",
                 "--outputs", "actuator_pressure", "--output-lags", "1", "--term",
                 "plunger_cmd(k-2) + 1e307*actuator_pressure(k-2)", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "train.csv: term `plunger_cmd(k-2) + 1e+307*actuator_pressure(k-2)` is inf" in err
    assert not out.exists()


def test_a_record_too_long_for_the_machine_is_refused_before_training(
        short_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The arrays that grow with the record (about 620 B per sample with 20 parameters) were
    not counted: 9e7 samples of a 2-term model (MDF4 resampled at 30 MHz) took the 24 GB of
    the machine and were killed after 5 minutes. They are refused up front now, against the
    machine's memory; a record that fits is not."""
    from ebs_surrogate.cli import main
    from ebs_surrogate.errors import DataError
    from ebs_surrogate.identification import fitchecks

    monkeypatch.setattr(fitchecks, "physical_memory", lambda: 24 * 1024**3)
    with pytest.raises(DataError, match=r"90,000,000 training samples with 20 parameters: "
                                        r"training would need about \d+ GiB"):
        fitchecks.check_size((2, 2), 2, 1, 90_000_000)
    fitchecks.check_size((2, 2), 2, 1, 3_600_000)  # an hour at 1 kHz

    monkeypatch.setattr(fitchecks, "physical_memory", lambda: 4 * 1024**2)  # 4 MiB
    out = tmp_path / "m.json"
    assert main(["train", "--data", str(short_dir / "train.csv"), "--inputs", "plunger_cmd",
                 "--outputs", "actuator_pressure", "--output-lags", "1", "--out",
                 str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "more than 80 % of this machine's" in err
    assert not out.exists()
