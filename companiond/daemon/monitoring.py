"""The failure monitor inside the daemon: off the control cycle's path, in its slack.

Each telemetry sample is queued as it arrives (a deque append, nothing else, so the ATTITUDE
that triggers a cycle reaches it as fast as before); after the cycle's setpoint has left,
the queued samples go through :class:`companiond.monitor.Monitor` (at most
:data:`SLACK_BATCH` per cycle, the rest in the next one). The daemon then logs each verdict
(WARNING), publishes it on ``companiond/<v>/monitor``, sends it to the ground station as a
STATUSTEXT at severity WARNING (ArduPilot routes the companion's broadcast to its other
ports), and with ``monitor.on_failure = "stand_down"`` stops commanding and refuses to
engage again (docs/monitor.md).
"""

from __future__ import annotations

from collections import deque

from companiond.config import MonitorConfig
from companiond.monitor import Monitor, Verdict, outputs_from_servo_map
from companiond.stack import Airframe

__all__ = ["QUEUE_SAMPLES", "SLACK_BATCH", "MonitorHook"]

#: Samples waiting for the monitor at most (about 8 s of the daemon's streams); beyond,
#: the oldest are dropped and counted: a monitor that falls behind must not grow memory.
QUEUE_SAMPLES = 1000
#: Samples judged in one cycle's slack at most (a burst waits for the next cycles).
SLACK_BATCH = 64


class MonitorHook:
    """The monitor's queue and its verdicts (the daemon does the I/O)."""

    def __init__(self, config: MonitorConfig, airframe: Airframe) -> None:
        self.config = config
        self.monitor = Monitor(outputs_from_servo_map(airframe.servos, f"airframe {airframe.name}"),
                               airframe)
        self.queue: deque = deque(maxlen=QUEUE_SAMPLES)
        self.verdicts: list[Verdict] = []
        self.dropped = 0

    def push(self, sample) -> None:
        """Queue one telemetry sample (O(1): the control path calls this)."""
        if len(self.queue) == QUEUE_SAMPLES:
            self.dropped += 1
        self.queue.append(sample)

    def drain(self, budget: int = SLACK_BATCH) -> list[Verdict]:
        """Judge up to ``budget`` queued samples, in order; the verdicts they completed."""
        out: list[Verdict] = []
        queue, update = self.queue, self.monitor.update
        for _ in range(min(budget, len(queue))):
            out += update(queue.popleft())
        self.verdicts += out
        return out

    @property
    def stands_down(self) -> bool:
        return self.config.on_failure == "stand_down"

    @property
    def refusal(self) -> str | None:
        """Why the daemon must not engage: a failure found with ``stand_down`` configured."""
        if self.stands_down and self.verdicts:
            return f"monitor found {self.verdicts[0].name} (monitor.on_failure = stand_down)"
        return None
