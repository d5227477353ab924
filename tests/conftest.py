"""Shared pytest fixtures."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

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


@pytest.fixture(scope="session")
def reference_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default data set written by ``ebs-surrogate generate`` (seed 0), once per session."""
    from ebs_surrogate.cli import main

    out = tmp_path_factory.mktemp("reference")
    assert main(["generate", "--out", str(out), "--seed", "0"]) == 0
    return out


@pytest.fixture(scope="session")
def short_dir(reference_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The first 8 s of the training set and 4 s of val1, for quick CLI runs."""
    from ebs_surrogate.data import read_csv, write_csv

    out = tmp_path_factory.mktemp("short")
    write_csv(read_csv(reference_dir / "train.csv").slice(0, 8001), out / "train.csv")
    write_csv(read_csv(reference_dir / "val1.csv").slice(0, 4001), out / "val1.csv")
    return out


@pytest.fixture(scope="session")
def physics_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The physics plant FMU (``export_physics_fmu``, validated), built once per session."""
    from ebs_surrogate.fmu.export import export_physics_fmu

    return Path(export_physics_fmu(tmp_path_factory.mktemp("phys") / "physics.fmu"))


@pytest.fixture(scope="session")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Random paper, actuator and large models: loaded model, model file and pythonfmu FMU,
    once per session."""
    from ebs_surrogate.fmu.export import export_model_fmu
    from ebs_surrogate.identification.modelfile import load_model, save_model
    from tests import models

    root = tmp_path_factory.mktemp("fmu")
    out: dict[str, Any] = {}
    for key, model in (("paper", models.paper_model()), ("actuator", models.actuator_model()),
                       ("large", models.large_model())):
        path = save_model(model, root / f"{key}.json")
        out[key] = {
            "model": load_model(path),
            "json": path,
            "fmu": export_model_fmu(path, root / "build" / f"{key}.fmu"),
        }
    return out


@pytest.fixture(scope="session")
def trained_presets(reference_dir: Path, tmp_path_factory: pytest.TempPathFactory
                    ) -> dict[str, Path]:
    """Model files of the ``paper`` and ``actuator`` presets trained with the defaults of
    ``ebs-surrogate train`` on the reference training data as the demo trains them (the
    actuator on ``train.csv`` and ``steps.csv``), once per session (slow)."""
    from ebs_surrogate.cli import main

    root = tmp_path_factory.mktemp("presets")
    out = {}
    records = {"paper": ["train.csv"], "actuator": ["train.csv", "steps.csv"]}
    for preset, files in records.items():
        path = root / f"{preset}.json"
        data = [arg for f in files for arg in ("--data", str(reference_dir / f))]
        assert main(["train", *data, "--preset", preset, "--out", str(path)]) == 0
        out[preset] = path
    return out


#: Session fixtures that generate the reference data, build FMUs or train presets: a test that
#: uses one is slow (it runs in the full suite, not in ``pytest -m "not slow"``).
SLOW_FIXTURES = frozenset({"reference_dir", "short_dir", "physics_fmu", "fmus", "trained_presets",
                           "slow_fmu", "si_plant", "surrogate_fmu", "suite_fmus", "built",
                           "native", "ident_dir", "narx_fits", "fitted"})


#: Modules that share the costliest session fixtures: the trained presets (about 45 s) and zig's
#: MinGW C runtime, which the first win64 build on a machine compiles (about 3.5 min on an empty
#: zig cache, as on CI).  With pytest-xdist (``-n``, see ``pyproject.toml``) one worker runs them
#: all, so each is built once per run, and they start first so that the other workers fill the
#: time around them.
SHARED_WORKER = frozenset({"test_fmu_native.py", "test_fmu_host.py", "test_identify.py"})
#: Modules scheduled right after the shared group: the single longest test (the whole demo).
EARLY = ("test_demo.py",)


def _group(item: pytest.Item) -> str:
    name = item.path.name
    return "shared-fixtures" if name in SHARED_WORKER else name


def _rank(item: pytest.Item) -> int:
    name = item.path.name
    if name in SHARED_WORKER:
        return 0
    return 1 if name in EARLY else 2


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every test that needs one of :data:`SLOW_FIXTURES` as ``slow``; group the tests
    for pytest-xdist's ``loadgroup`` scheduling (a module per worker, :data:`SHARED_WORKER`
    together) and put the long groups first.  The order within a module is kept."""
    for item in items:
        if SLOW_FIXTURES.intersection(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
        item.add_marker(pytest.mark.xdist_group(_group(item)))
    items.sort(key=_rank)
