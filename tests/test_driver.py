"""The host side of chunked runs: a sign of life where stderr is not a terminal."""

import re

from jaxtissue.driver import progress


def test_progress_without_a_terminal_prints_a_start_line_and_the_expected_time(capsys):
    assert list(progress(range(5), total=5, desc="job")) == list(range(5))
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "job: 5 chunks"
    assert re.fullmatch(r"job: [0-9.]+ s per chunk after compilation; about \d+ s to go",
                        lines[1]) and len(lines) == 2


def test_progress_is_silent_when_switched_off_or_short(capsys):
    assert list(progress(range(5), total=5, enabled=False)) == list(range(5))
    assert list(progress(range(2), total=2)) == [0, 1]
    assert capsys.readouterr().err == ""
