"""``serve``'s periodic copy of the frame counters into its log: a failing log never stops
detection (issue 18: a full disk made ``serve --log`` exit)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import openpyxl
import pytest

from service.cli.service_cmds import copy_totals
from service.sinks import open_sink
from service.stats import ServiceStats


class _FullDisk:
    path = "/full/run.xlsx"

    def set_totals(self, totals: Mapping[str, int]) -> None:
        raise OSError(28, "No space left on device")


def test_a_failing_log_is_counted_not_raised(caplog: pytest.LogCaptureFixture) -> None:
    stats = ServiceStats()
    for _ in range(3):
        assert copy_totals(_FullDisk(), stats) is False
    errors = stats.snapshot()["sink_errors"]
    assert errors["/full/run.xlsx"]["errors"] == 3
    assert "No space left on device" in errors["/full/run.xlsx"]["last_error"]
    logged = [r for r in caplog.records if "frame counters could not be written" in r.message]
    assert len(logged) == 1  # the first failure, not every one


def test_a_closed_workbook_is_counted_and_a_good_one_gets_the_totals(tmp_path: Path) -> None:
    stats = ServiceStats()
    sink = open_sink(tmp_path / "run.xlsx", run_info={})
    assert copy_totals(sink, stats) is True
    sink.close()
    assert copy_totals(sink, stats) is False  # writing to a closed log: counted
    assert stats.snapshot()["sink_errors"][str(tmp_path / "run.xlsx")]["errors"] == 1
    assert "Run" in openpyxl.load_workbook(tmp_path / "run.xlsx").sheetnames
