"""The foxglove_server child's end of gr-bringup's link (nodes/foxglove_link.py is the parent's):
the environment the parent sets, the frames on stdin, the report pipe, and dying with the
parent."""
from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time

from gr_live_view.core.live_view import LinkFrames, read_frames


class ParentLink:
    """The child's end of gr-bringup's link (nodes/foxglove_link.py): stdin carries frames
    (core/live_view.LinkFrames: the graph's time, the topics the parent taps and their messages)
    and ends when the parent ends, however it ends (EOF: then this process stops as on SIGTERM);
    the report pipe carries one JSON object a line back: {"port": N} once listening, the
    counters about once a second."""

    REPORT_PERIOD_S = 1.0

    def __init__(self, node, report_fd: int, sim_clock: bool):
        self.node = node
        self.sim_clock = sim_clock
        self.time_ns: int | None = None
        self._report_fd = report_fd
        os.set_blocking(report_fd, False)    # a parent that stops reading never blocks us
        self._reported_at = -1e9
        threading.Thread(target=self._read, name='foxglove-link', daemon=True).start()

    @classmethod
    def from_env(cls, node, standalone: bool) -> 'ParentLink | None':
        fd = os.environ.get(LINK_REPORT_FD_ENV)
        if not standalone or not fd:
            return None
        link = cls(node, int(fd), os.environ.get(LINK_CLOCK_ENV) == '1')
        link.send({'port': node.port})
        return link

    def _read(self) -> None:
        try:
            for kind, value in read_frames(sys.stdin.buffer):
                if kind == LinkFrames.TIME:
                    self.time_ns = value
                else:
                    self.node.feed(kind, value)
        except (ValueError, OSError) as exc:    # out of step with the parent: a bug of ours
            print(f'foxglove_server: the link from gr-bringup broke: {exc!r}', file=sys.stderr,
                  flush=True)
        os.kill(os.getpid(), signal.SIGTERM)    # the parent is gone: the clean stop path

    def send(self, obj: dict) -> None:
        try:   # one line < PIPE_BUF: written whole or not at all
            os.write(self._report_fd, (json.dumps(obj) + '\n').encode())
        except OSError:
            pass    # full (dropped: the next report says it all) or the parent is gone

    def report_counters(self, node, force: bool = False) -> None:
        t = time.monotonic()
        if force or t - self._reported_at >= self.REPORT_PERIOD_S:
            self._reported_at = t
            self.send({'forwarded': node.forwarded, 'client_messages': node.client_messages,
                       'client_dropped': node.client_dropped, 'fed_dropped': node.fed_dropped})


LINK_REPORT_FD_ENV = 'GR_FOXGLOVE_REPORT_FD'
LINK_CLOCK_ENV = 'GR_FOXGLOVE_LINK_CLOCK'
LINK_PARENT_ENV = 'GR_FOXGLOVE_PARENT_PID'


def die_with_parent() -> bool:
    """As a link child: SIGTERM when the parent dies (prctl PDEATHSIG, Linux), also on SIGKILL of
    the parent; False if the parent is already gone."""
    parent = os.environ.get(LINK_PARENT_ENV)
    if not parent:
        return True
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)  # SET_PDEATHSIG
    except (OSError, AttributeError):
        pass    # not Linux: the stdin watch alone
    return os.getppid() == int(parent)
