"""The ``stepagent`` command: the sim sub-command and its error handling."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from agent.cli import main

from ..conftest import free_port


@pytest.fixture(autouse=True)
def data_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("STEPAGENT_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.delenv("STEPAGENT_SIM_USERS", raising=False)
    return tmp_path / "data"


def test_sim_once_prints_endpoint_security_and_tags(
    capsys: pytest.CaptureFixture[str], data_dir: Path
) -> None:
    """The default (secure) server starts, prints what a client needs, and stops."""
    port = free_port()
    assert main(["sim", "--once", "--port", str(port), "--lockstep"]) == 0
    out = capsys.readouterr().out
    assert f"opc.tcp://127.0.0.1:{port}/stepagent/sim" in out
    assert "Basic256Sha256/SignAndEncrypt" in out
    assert "None/None" not in out
    assert "TIC-101.PV" in out
    assert "FI-102.PV" in out
    creds = data_dir / "sim" / "credentials.json"
    assert stat.S_IMODE(os.stat(creds).st_mode) == 0o600
    password = creds.read_text().split('"')[3]
    assert password not in out
    assert (data_dir / "sim" / "pki" / "server-cert.der").is_file()


def test_sim_insecure_says_so(capsys: pytest.CaptureFixture[str]) -> None:
    """--allow-insecure adds the None policy and the listing shows it."""
    assert main(["sim", "--once", "--port", str(free_port()), "--allow-insecure"]) == 0
    assert "None/None" in capsys.readouterr().out


def test_bad_plant_file_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A broken plant file gives one line on stderr naming the field, and exit status 2."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\ndt_s: -1\n")
    assert main(["sim", "--once", "--plant", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("stepagent: ")
    assert "dt_s" in err[0]
    assert "-1" in err[0]


def test_bad_setting_names_the_variable(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """An invalid STEPAGENT_* variable is reported by name with its value."""
    monkeypatch.setenv("STEPAGENT_LOG_FORMAT", "xml")
    assert main(["sim", "--once"]) == 2
    err = capsys.readouterr().err
    assert "STEPAGENT_LOG_FORMAT" in err
    assert "'xml'" in err


def test_secret_users_are_never_shown(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Users from STEPAGENT_SIM_USERS are listed by name only."""
    monkeypatch.setenv("STEPAGENT_SIM_USERS", '{"alice": "hunter2-hunter2"}')
    assert main(["sim", "--once", "--port", str(free_port()), "--lockstep"]) == 0
    captured = capsys.readouterr()
    assert "alice" in captured.out
    assert "hunter2" not in captured.out + captured.err


def test_a_bad_speed_is_refused_before_anything_is_written(
    capsys: pytest.CaptureFixture[str], data_dir: Path
) -> None:
    """--speed nan is one line naming --speed, and no credentials or certificate are made."""
    assert main(["sim", "--once", "--port", str(free_port()), "--speed", "nan"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "--speed" in err[0]
    assert not data_dir.exists()


def test_sim_insecure_beyond_loopback_is_one_line_and_nothing_written(
    capsys: pytest.CaptureFixture[str], data_dir: Path
) -> None:
    """--allow-insecure with --host 0.0.0.0 is one line, exit 2, and no credentials made."""
    args = ["sim", "--once", "--allow-insecure", "--host", "0.0.0.0", "--port", str(free_port())]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("stepagent: ")
    assert "0.0.0.0" in err[0]
    assert "loopback" in err[0]
    assert not data_dir.exists()
