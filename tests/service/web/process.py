"""A service in a process of its own (``stepagent serve --lockstep``, its embedded
simulated heater) on a fixed loopback port, so a test can kill it (SIGKILL) and start it
again on the same port, its data directory and database kept."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

__all__ = ["ServiceProcess", "loopback_port"]

STARTUP_S = 60.0  # wall-clock bound of one start


def loopback_port() -> int:
    """A free loopback TCP port."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServiceProcess:
    """``stepagent serve`` as a child process.

    Parameters
    ----------
    root
        Where its data directory (``data``, its SQLite database inside) and log go.
    config
        Its config directory (plans, plants).
    port
        The loopback port it listens on, each start.
    """

    def __init__(self, root: Path, config: Path, port: int) -> None:
        self.port = port
        self.url = f"http://127.0.0.1:{port}"
        self._log = root / "service.log"
        self._env = {
            **os.environ,
            "PYTHONUNBUFFERED": "1",
            "STEPAGENT_DATA_DIR": str(root / "data"),
            "STEPAGENT_CONFIG_DIR": str(config),
            "STEPAGENT_INSTANCE": "unit-p",
        }
        self._env.pop("STEPAGENT_DCS_ENDPOINT", None)  # the embedded simulator
        self._env.pop("STEPAGENT_DATABASE_URL", None)  # SQLite in its data directory
        self._proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        """Start it and return once its health answers (within :data:`STARTUP_S`)."""
        with self._log.open("ab") as log:
            self._proc = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "agent.cli",
                    "serve",
                    "--port",
                    str(self.port),
                    "--lockstep",
                ],
                env=self._env,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        deadline = time.monotonic() + STARTUP_S
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                raise RuntimeError(f"the service exited: {self._log.read_text()[-2000:]}")
            try:
                if httpx.get(self.url + "/api/v1/health", timeout=2.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)  # polling a child's start: no lockstep clock to wait on
        raise TimeoutError(f"the service did not answer in {STARTUP_S} s")

    def admin_password(self) -> str:
        """The first start's admin password, from the file its log names."""
        found = re.search(r"password in (\S+)", self._log.read_text())
        if found is None:
            raise RuntimeError("no admin password file in the service's log")
        return Path(found.group(1)).read_text().strip()

    def kill(self) -> None:
        """SIGKILL, as a crash: nothing of its own runs on the way out."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.send_signal(signal.SIGKILL)
            self._proc.wait(timeout=30)

    def stop(self) -> None:
        """SIGTERM and wait (its runs go back through their return), else SIGKILL."""
        if self._proc is None or self._proc.poll() is not None:
            return
        self._proc.send_signal(signal.SIGTERM)
        try:
            self._proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.kill()
