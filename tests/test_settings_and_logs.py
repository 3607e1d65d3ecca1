"""Settings read from the environment, secrets hidden, and structured logs with context."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest
import structlog

from agent.errors import ConfigError, SettingsError, StepAgentError
from agent.logs import configure_logging, get_logger
from agent.settings import load_settings


def test_settings_from_environment_hide_secrets(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """STEPAGENT_* variables are read; passwords print as stars."""
    monkeypatch.setenv("STEPAGENT_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("STEPAGENT_SIM_USERS", '{"op": "very-secret-pw"}')
    s = load_settings()
    assert s.data_dir == tmp_path
    assert s.sim_users["op"].get_secret_value() == "very-secret-pw"
    assert "very-secret-pw" not in repr(s)


def test_bad_secret_setting_does_not_echo_the_value(monkeypatch: pytest.MonkeyPatch) -> None:
    """A malformed user table is reported without showing what was typed."""
    monkeypatch.setenv("STEPAGENT_SIM_USERS", '{"op": 12345678}')
    with pytest.raises(SettingsError) as info:
        load_settings()
    assert "12345678" not in str(info.value)
    assert "STEPAGENT_SIM_USERS" in str(info.value)


def test_errors_share_one_root() -> None:
    """Every bad-input error is a ConfigError and a StepAgentError."""
    err = SettingsError("environment", "STEPAGENT_X", "y", "why")
    assert isinstance(err, ConfigError)
    assert isinstance(err, StepAgentError)
    assert str(err) == "environment: STEPAGENT_X = 'y': why"


def test_json_logs_carry_bound_context(capsys: pytest.CaptureFixture[str]) -> None:
    """Context bound through contextvars appears on every JSON event."""
    configure_logging("json", "info")
    structlog.contextvars.bind_contextvars(run_id="run-42", tag="TIC-101")
    try:
        get_logger("test").info("moved", value=55.0)
    finally:
        structlog.contextvars.clear_contextvars()
    event = json.loads(capsys.readouterr().err.strip().splitlines()[-1])
    assert event["event"] == "moved"
    assert event["run_id"] == "run-42"
    assert event["tag"] == "TIC-101"
    assert event["level"] == "info"
    configure_logging("console", "info")


def test_standard_library_logs_come_out_in_the_same_format(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """asyncua's own warning (standard-library logging) is one JSON event like ours, with
    its logger name and the run's bound context; its info chatter stays out; configuring
    twice does not print a line twice."""
    configure_logging("json", "info")
    configure_logging("json", "info")
    structlog.contextvars.bind_contextvars(run_id="run-42")
    try:
        logging.getLogger("asyncua.client.client").warning(
            "Requested session timeout to be %sms, got %sms instead", 3600000, 600000
        )
        logging.getLogger("asyncua.client.ua_client").info("chatter")
    finally:
        structlog.contextvars.clear_contextvars()
    lines = capsys.readouterr().err.strip().splitlines()
    events = [json.loads(line) for line in lines]
    assert len(events) == 1, lines
    (event,) = events
    assert event["event"] == "Requested session timeout to be 3600000ms, got 600000ms instead"
    assert event["logger"] == "asyncua.client.client"
    assert event["level"] == "warning"
    assert event["run_id"] == "run-42"
    configure_logging("console", "info")
