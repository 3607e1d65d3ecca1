"""The **heartbeat**: the DCS watchdog refreshed every interval while the test runs,
so the DCS's own fallback takes the loops if the agent goes silent."""

from __future__ import annotations

from datetime import timedelta

from agent.errors import (
    PlantRejectedError,
    RecordError,
    TransportError,
    UnaccountedError,
    WriteRejectedError,
)
from agent.logs import get_logger
from agent.run.kernel.monitor import Abort, AbortCause
from agent.run.parts.shared import RunningTest, TestEnds

__all__ = ["Heartbeat"]

_log = get_logger(__name__)


class Heartbeat:
    """The DCS watchdog of ``test``'s plan refreshed."""

    def __init__(self, test: RunningTest) -> None:
        self.test = test

    async def run(self) -> None:
        """The DCS watchdog refreshed every interval (count 1 was ready()'s). A refresh
        not sent (the connection lost, a read refused, a reply lost) is sent again at the
        next interval; one the DCS refuses by its own status ends the test
        ``plant_refused``, the MVs walked back."""
        hb = self.test.plan.run.heartbeat
        assert hb is not None  # only started when the plan names one
        k = 1
        try:
            while not self.test.live.finished:
                if not await self.test.sleep_or_end(
                    self.test.t0 + timedelta(seconds=k * hb.interval_s)
                ):
                    break
                if self.test.live.finished:
                    break
                try:
                    await self.test.guard.heartbeat(k % 1_000_000 + 1)
                except RecordError as exc:
                    raise TestEnds(Abort(AbortCause.RECORD_FAILED, str(exc))) from None
                except UnaccountedError as exc:
                    raise TestEnds(Abort(AbortCause.SERVER_RESTARTED, str(exc))) from None
                except WriteRejectedError as exc:
                    # Never to be delivered: the DCS's watchdog would trip and its own
                    # fallback take the loops, not put the MVs back. The agent does that.
                    why = f"the DCS refused the watchdog write, so the test ends: {exc}"
                    raise TestEnds(Abort(AbortCause.PLANT_REFUSED, why, hb.node)) from None
                except PlantRejectedError as exc:  # a read before it refused (busy)
                    _log.warning(
                        "heartbeat not sent (a read refused); next interval", reason=str(exc)
                    )
                except TransportError as exc:  # lost, or sent and its reply lost
                    _log.warning("heartbeat not sent", reason=str(exc))
                k += 1
        finally:
            await self.test.clock.leave()
