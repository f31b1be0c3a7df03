"""Service settings: TOML tables and overrides, the zenoh config layering, session errors."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import pytest
import zenoh

from segmentation.core.errors import ConfigError
from segmentation.core.settings import to_mapping
from service.cli import main
from service.net.config import (
    ZENOH_OVERHEAD_BYTES,
    ServiceSettings,
    SessionError,
    ZenohSettings,
    load_service_settings,
    open_zenoh_session,
    service_toml,
    zenoh_config,
)
from service.net.wireheader import MAX_MESSAGE_BYTES

ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_toml_tables_and_overrides(tmp_path: Path) -> None:
    toml = tmp_path / "svc.toml"
    toml.write_text('[service]\nprefix = "lab/rgbd"\nworkers = 1\n'
                    '[zenoh]\nmode = "client"\nconnect = ["tcp/10.0.0.1:7447"]\n'
                    '[pipeline.classifier]\nmodel = "tabletop"\nmin_confidence = 0.6\n')
    s = load_service_settings(toml, {"zenoh": {"multicast": False}, "workers": 2})
    assert (s.prefix, s.workers) == ("lab/rgbd", 2)  # the override wins over the file
    assert s.zenoh == ZenohSettings(mode="client", connect=("tcp/10.0.0.1:7447",), multicast=False)
    assert s.pipeline.classifier.model == "tabletop" and s.pipeline.classifier.min_confidence == 0.6
    assert s.instance  # generated when empty


def test_the_old_name_predict_percent_still_works_with_a_warning(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    toml = tmp_path / "svc.toml"
    toml.write_text('[pipeline.classifier]\npredict_percent = 0.6\n')
    with caplog.at_level("WARNING"):
        s = load_service_settings(toml)
    assert s.pipeline.classifier.min_confidence == 0.6
    assert [r.getMessage() for r in caplog.records] == [
        f"{toml}: [pipeline.classifier] predict_percent is deprecated; use min_confidence"]
    toml.write_text('[pipeline.classifier]\npredict_percent = 0.6\nmin_confidence = 0.5\n')
    with pytest.raises(ConfigError, match="predict_percent and min_confidence"):
        load_service_settings(toml)


@pytest.mark.parametrize("command", [["serve"], ["evaluate", "m.onnx", "data", "--out", "ev"]])
def test_the_old_flag_predict_percent_still_works_with_a_warning(
        command: list[str], caplog: pytest.LogCaptureFixture) -> None:
    from service.cli import build_parser

    parser = build_parser()
    assert parser.parse_args([*command, "--min-confidence", "0.7"]).min_confidence == 0.7
    assert not caplog.records
    with caplog.at_level("WARNING"):
        assert parser.parse_args([*command, "--predict-percent", "0.7"]).min_confidence == 0.7
    assert [r.getMessage() for r in caplog.records] == [
        "--predict-percent is deprecated; use --min-confidence"]


@pytest.mark.parametrize(("text", "match"), [
    ("[service]\nworkers = 0\n", r"service.workers: got 0; accepted: an integer >= 1"),
    ('[service]\nprefix = "rgbd/*"\n', r"service.prefix: got 'rgbd/\*'; accepted: key chunks"),
    ('[service]\nsources = "robot1//x"\n', r"service.sources: got 'robot1//x'; accepted: a key"),
    ('[service]\nsources = "@service/*"\n', r"service.sources: got '@service/\*'; accepted: chunks"),
    ('[service]\ninstance = "lab/pc"\n', r"service.instance: got 'lab/pc'; accepted: one key chunk"),
    ("[service]\nmax_pending_mb = 0\n", r"service.max_pending_mb: got 0; accepted: an integer >= 1"),
    ("[service]\nmax_queries = 0\n", r"service.max_queries: got 0; accepted: an integer >= 1"),
    ("[service]\nworker_processes = -1\n", r"service.worker_processes: got -1; accepted: an integer 0 to 64"),
    ("[service]\nworker_processes = true\n", r"service.worker_processes: got True; accepted: an integer"),
    ("[service]\nmax_sources = 0\n", r"service.max_sources: got 0; accepted: an integer >= 1"),
    ("[service]\nsource_idle_s = 0.5\n", r"service.source_idle_s: got 0.5; accepted: seconds >= 1"),
    ("[service]\nwrokers = 2\n", r"service.wrokers: unknown setting; accepted: \["),
    ("[service]\n[camera]\nfps = 3\n", r"unknown table \[camera\]; accepted: \[service\]"),
])
def test_bad_settings_name_the_field(tmp_path: Path, text: str, match: str) -> None:
    toml = tmp_path / "bad.toml"
    toml.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_service_settings(toml)


def test_zenoh_file_is_passed_through_with_flags_on_top(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "router", listen: { endpoints: ["tcp/127.0.0.1:7000"] },\n'
                 '  // a comment, as JSON5 allows\n  scouting: { multicast: { enabled: true } } }')
    conf = zenoh_config(ZenohSettings(config_file=str(f), mode="peer", multicast=False))
    assert json.loads(conf.get_json("mode")) == "peer"  # the flag on top of the file
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7000"]  # the file's
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


def _rx_max(conf: zenoh.Config) -> int:
    return int(json.loads(conf.get_json("transport/link/rx/max_message_size")))


def test_zenoh_reassembles_no_message_beyond_the_frame_limit(tmp_path: Path) -> None:
    assert _rx_max(zenoh_config(ZenohSettings())) == MAX_MESSAGE_BYTES + ZENOH_OVERHEAD_BYTES  # not 1 GiB
    assert _rx_max(zenoh_config(ZenohSettings(), max_message_bytes=1000)) == 1000 + ZENOH_OVERHEAD_BYTES
    f = tmp_path / "z.json5"
    for file_value, expected in ((5000, 5000), (2**30, 1000 + ZENOH_OVERHEAD_BYTES)):  # the lower wins
        f.write_text(f"{{ transport: {{ link: {{ rx: {{ max_message_size: {file_value} }} }} }} }}")
        conf = zenoh_config(ZenohSettings(config_file=str(f)), max_message_bytes=1000)
        assert _rx_max(conf) == expected


def test_bad_zenoh_files_are_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"zenoh.config_file: .*nothing.json5 not found"):
        zenoh_config(ZenohSettings(config_file=str(tmp_path / "nothing.json5")))
    f = tmp_path / "broken.json5"
    f.write_text('{ mode: "peer", oops')
    with pytest.raises(ConfigError, match=r"zenoh.config_file .*broken.json5: ") as info:
        zenoh_config(ZenohSettings(config_file=str(f)))
    assert ".rs:" not in str(info.value)  # zenoh's Rust source location is cut off


def test_sessions_zenoh_refuses_are_session_errors() -> None:
    port = _free_port()  # closed again: nothing listens there
    t0 = time.monotonic()
    with pytest.raises(SessionError, match=rf"could not open a client session \(connect "
                                           rf"tcp/127.0.0.1:{port}, listen -\): Unable to connect"):
        open_zenoh_session(ZenohSettings(mode="client", connect=(f"tcp/127.0.0.1:{port}",),
                                         multicast=False))
    assert time.monotonic() - t0 < 30
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = taken.getsockname()[1]
        with pytest.raises(SessionError, match=r"listen tcp/127.0.0.1:\d+\): .*Address already in "
                                               r"use") as info:
            open_zenoh_session(ZenohSettings(listen=(f"tcp/127.0.0.1:{busy}",), multicast=False))
    assert ".rs:" not in str(info.value)


def test_serve_exits_1_with_the_message_when_the_session_cannot_open(
        capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["serve", "--listen", "tcp/127.0.0.1:99999", "--no-multicast"])
    err = capsys.readouterr().err
    assert code == 1
    assert ("rgbd-detect serve: error: zenoh: could not open a peer session (connect -, listen "
            "tcp/127.0.0.1:99999): invalid port value") in err
    assert "Traceback" not in err


def test_the_example_config_is_every_default_setting_documented() -> None:
    example = ROOT / "docs" / "service.example.toml"
    assert example.read_text() == service_toml(ServiceSettings(), example=True), (
        "docs/service.example.toml is out of date: regenerate it with python -c 'from "
        "service.net.config import *; print(service_toml(ServiceSettings(), example=True), end=\"\")'"
        " > docs/service.example.toml")
    loaded = to_mapping(load_service_settings(example))
    assert loaded == to_mapping(ServiceSettings(instance=loaded["instance"]))
    assert "# Sources the service keeps state for at a time" in example.read_text()


def test_print_config_is_the_effective_config_and_reads_back(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--print-config", "--workers", "1", "--prefix", "lab/x",
                 "--model", "tabletop", "--no-multicast"]) == 0
    out = tmp_path / "printed.toml"
    out.write_text(capsys.readouterr().out)
    s = load_service_settings(out)
    assert (s.workers, s.prefix, s.zenoh.multicast) == (1, "lab/x", False)
    assert s.pipeline.classifier.model == "tabletop"
