"""rgiwm_common.noderun.StopFlag in-process (its handler called directly, no signal sent)."""

import signal
import time

import pytest

from rgiwm_common.noderun import StopFlag


def test_first_signal_sets_the_flag_and_notes_when():
    flag = StopFlag()
    assert not flag and flag.signals == 0
    before = time.monotonic()
    flag._handle(signal.SIGTERM, None)
    assert flag and flag.signal_name == 'SIGTERM' and flag.signals == 1
    assert before <= flag.at_monotonic_s <= time.monotonic()


def test_second_signal_exits_by_default():
    flag = StopFlag()
    flag._handle(signal.SIGINT, None)
    with pytest.raises(SystemExit) as err:
        flag._handle(signal.SIGINT, None)
    assert err.value.code == 128 + signal.SIGINT


def test_second_signal_only_counted_when_the_loop_decides():
    flag = StopFlag(exit_on_second=False)
    flag._handle(signal.SIGINT, None)
    at = flag.at_monotonic_s
    flag._handle(signal.SIGTERM, None)
    flag._handle(signal.SIGINT, None)
    assert flag.signals == 3 and flag.signal_name == 'SIGINT' and flag.at_monotonic_s == at
