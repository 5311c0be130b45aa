"""The progress bar: on its stream only when enabled, ending where the work got to."""

import io

from pcbgantry.progress import Progress


def last_line(buf: io.StringIO) -> str:
    return buf.getvalue().rstrip("\n").split("\r")[-1]


def test_finish_complete_and_stopped_short():
    buf = io.StringIO()
    p = Progress(stream=buf, force=True)
    p.stage("stream 10 cycles", 10)
    p.set(3)
    p.finish(complete=False)
    assert "30.0%" in last_line(buf) and buf.getvalue().endswith("\n")
    p.stage("again", 4)
    p.set(1)
    p.finish()
    assert "100.0%" in last_line(buf)


def test_quiet_and_not_a_terminal_write_nothing():
    for p in (Progress(enabled=False, stream=io.StringIO(), force=True), Progress(stream=io.StringIO())):
        p.stage("work", 5)
        p.advance(2)
        p.finish()
        assert p.stream.getvalue() == ""
