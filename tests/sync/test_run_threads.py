"""The sync pipeline's worker threads stop cleanly when the run is interrupted."""

import signal
import time

import pytest

from toolkit.sync.run import _Worker


def _raise_keyboard_interrupt(*_):
    raise KeyboardInterrupt


def test_ctrl_c_while_draining_waits_for_the_item_in_hand_and_drops_the_rest():
    """Ctrl-C during the final join must not let the output be closed under a running write."""
    done = []

    def slow(item):
        time.sleep(0.3)
        done.append(item)

    old = signal.signal(signal.SIGALRM, _raise_keyboard_interrupt)
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.1)  # fires while __exit__ waits for item 1
        with pytest.raises(KeyboardInterrupt), _Worker(slow, "test-worker") as worker:
            worker.put(1)
            worker.put(2)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert worker.done.is_set()  # nothing runs once the block is left
    assert done == [1]  # the item in hand finished, the queued one was dropped


def test_errors_in_the_worker_reach_the_producer():
    def bad(item):
        raise ValueError(f"bad item {item}")

    with pytest.raises(ValueError, match="bad item 1"), _Worker(bad, "test-worker") as worker:
        worker.put(1)
