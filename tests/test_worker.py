"""The demo's worker process: its result, its errors, and the run in-process when it dies."""

from __future__ import annotations

import multiprocessing
import os

import pytest

from ebs_surrogate.errors import DataError
from ebs_surrogate.reporting.worker import Beside


def where(tag: str) -> tuple[str, int]:
    return tag, os.getpid()


def refuse(name: str) -> None:
    raise DataError(f"{name}: refused", argument="out_dir")


def die_in_worker(tag: str) -> str:
    if multiprocessing.parent_process() is not None:
        os._exit(3)  # the worker ends without an answer
    return f"{tag} in the caller"


def test_the_function_runs_in_another_process():
    with Beside(where, "paper") as job:
        tag, pid = job.result()
    assert tag == "paper" and pid != os.getpid()


def test_an_error_in_the_worker_is_raised_by_result():
    with Beside(refuse, "paper") as job, pytest.raises(DataError, match="paper: refused") as err:
        job.result()
    assert err.value.argument == "out_dir"


def test_a_worker_that_dies_is_replaced_by_a_run_here():
    with Beside(die_in_worker, "study") as job:
        assert job.result() == "study in the caller"


def test_disabled_runs_in_the_caller():
    with Beside(where, "paper", enabled=False) as job:
        assert job.result() == ("paper", os.getpid())
