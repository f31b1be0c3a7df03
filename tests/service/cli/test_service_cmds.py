"""The networked commands: ``serve``'s periodic copy of the frame counters into its log (a
failing log never stops detection; issue 18: a full disk made ``serve --log`` exit), and
``replay``, ``watch`` and ``status`` against an endpoint where nothing listens, and ``serve``
not dumping its config into its log (issue 19)."""

from __future__ import annotations

import signal
import time
import uuid
from collections.abc import Mapping
from pathlib import Path

import openpyxl
import pytest

from service.cli import main
from service.cli.service_cmds import copy_totals
from service.net.client import open_session
from service.net.config import ZenohSettings
from service.sinks import open_sink
from service.stats import ServiceStats
from tests.service.conftest import free_port, start_service, wait_alive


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


# replay, watch and status against an endpoint where nothing listens (issue 19): one error line
# naming the endpoint and exit 1 within --timeout, not "published 5 frames", a wait forever or
# "0 live instance(s)" without the endpoint.
DEAD_TIMEOUT_S = 0.5  # the --timeout the dead-endpoint tests give
DEAD_SLACK_S = 10.0  # what opening a session and a busy shared machine may add to it


@pytest.mark.timeout(120)  # a watch that waits forever fails here, not at the suite's limit
@pytest.mark.parametrize("command", [["replay", "synthetic:1:5", "--fps", "100"],
                                     ["watch"], ["status"]])
def test_a_dead_endpoint_fails_naming_it_within_the_timeout(
        command: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    code = main([*command, "--connect", endpoint, "--no-multicast",
                 "--timeout", str(DEAD_TIMEOUT_S)])
    assert time.monotonic() - t0 < DEAD_TIMEOUT_S + DEAD_SLACK_S
    out, err = capsys.readouterr()
    assert code == 1 and "published" not in out and "live instance" not in out
    assert err.splitlines()[-1].startswith(
        f"rgbd-detect {command[0]}: error: zenoh: nothing answered at connect {endpoint} "
        f"within {DEAD_TIMEOUT_S:g} s")


@pytest.mark.timeout(180)
def test_serve_does_not_log_its_whole_config() -> None:
    """A real ``serve``: its output starts with the serving line, not a one-line dump of every
    setting at INFO (issue 19)."""
    prefix, instance = f"t{uuid.uuid4().hex[:8]}", "quiet-log"
    proc, endpoint = start_service(prefix, instance=instance)
    try:
        with open_session(ZenohSettings(mode="peer", connect=(endpoint,),
                                        multicast=False)) as session:
            wait_alive(session, prefix, instance, proc)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    assert f"serving {prefix}/**/frame as {instance}" in out
    assert "effective config" not in out and '"pipeline"' not in out, out
