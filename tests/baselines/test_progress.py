"""Progress: a bar on a terminal, one log line per step (or per interval) in a file or a pipe."""

import io

from baselines.progress import Progress


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_off_a_terminal_each_step_is_one_line_with_its_count_eta_and_postfix():
    out = io.StringIO()
    with Progress(3, "score rl2-sac", "split", every_s=0, stream=out) as bar:
        for split in ("train", "test-0", "test-1"):
            bar.update(1, split=split, score=41.25)
    lines = out.getvalue().splitlines()
    assert len(lines) == 3 and "\r" not in out.getvalue()
    assert lines[0].startswith("score rl2-sac: 1/3 split (33%), ") and "ETA" in lines[0]
    assert lines[0].endswith("; split=train, score=41.2")
    assert lines[-1].startswith("score rl2-sac: 3/3 split (100%), ") and "ETA" not in lines[-1]


def test_many_short_steps_log_once_per_interval_and_always_the_last():
    out = io.StringIO()
    bar = Progress(500, "RL2", initial=100, every_s=3600, stream=out)
    for _ in range(400):
        bar.update(1)
    assert out.getvalue().splitlines() == [bar.line()] and bar.line().startswith("RL2: 500/500 it (100%)")


def test_disabled_progress_writes_nothing_and_a_terminal_gets_tqdms_bar():
    quiet = io.StringIO()
    Progress(2, "x", enabled=False, stream=quiet).update(2)
    assert quiet.getvalue() == ""
    terminal = Terminal()
    bar = Progress(2, "members", "member", stream=terminal)
    bar.grow(1)
    bar.update(3, epsilon=0.4)
    bar.close()
    assert "members" in terminal.getvalue() and "3/3" in terminal.getvalue() and "epsilon=0.4" in terminal.getvalue()
