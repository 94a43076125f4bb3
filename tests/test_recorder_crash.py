"""A recorder process killed with SIGKILL loses at most 1 s (one flush period + slack), and
what it wrote reads back (NonSeekingReader up to the last complete chunk; see
shield.recorder.flightlog)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader

from shield.recorder.flightlog import read_flight_log

pytestmark = pytest.mark.integration

# The shipped flush period (configs/recorder.toml): 0.7 s, so that with the flusher thread
# waking up to 0.3 s late on a loaded machine a crash still loses at most 1 s.
FLUSH_PERIOD_S = 0.7
SLACK_S = 0.3

WRITER = """
import sys, time
from shield.recorder.flightlog import FlightLogWriter
log = FlightLogWriter(sys.argv[1], flush_period_s=float(sys.argv[2]))
log.add_channel("rov/rov0/policy/proposal", message_encoding="json", schema_name="x",
                schema_encoding="jsonschema", schema_data=b"{}")
print("ready", flush=True)
i = 0
while True:
    log.write("rov/rov0/policy/proposal", b'{"i": %d}' % i, sequence=i)
    i += 1
    time.sleep(0.005)
"""


@pytest.mark.parametrize("run_s", [2.45, 3.0])
def test_sigkill_loses_less_than_one_second(tmp_path: Path, run_s: float) -> None:
    writer = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(tmp_path), str(FLUSH_PERIOD_S)],
        stdout=subprocess.PIPE,
    )
    assert writer.stdout.readline().strip() == b"ready"
    time.sleep(run_s)
    killed_at = time.time_ns()
    writer.send_signal(signal.SIGKILL)
    writer.wait(timeout=10)
    (path,) = tmp_path.glob("*.mcap")

    # What mcap itself does with the cut file: the seeking reader cannot find a summary.
    with open(path, "rb") as stream, pytest.raises(McapError):
        list(make_reader(stream).iter_messages())

    readout = read_flight_log(path)
    assert readout.truncated
    sequences = [m.sequence for m in readout.messages]
    assert sequences == list(range(len(sequences)))  # no gap up to the cut
    assert len(sequences) > 100  # more than a second of messages made it to disk
    lost_s = (killed_at - readout.messages[-1].log_time_ns) / 1e9
    assert 0 <= lost_s <= FLUSH_PERIOD_S + SLACK_S <= 1.0, lost_s
