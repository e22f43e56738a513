"""An agent's resends of one service call wait longer each time, up to a cap."""
import pytest

from feddpr_agents.retry import MAX_BACKOFF_FACTOR, reply_deadline_s


def test_each_resend_waits_twice_as_long_up_to_the_cap():
    waits = [reply_deadline_s(10.0, attempt) for attempt in range(6)]
    assert waits == [10.0, 20.0, 40.0, 80.0, 80.0, 80.0]
    assert max(waits) == 10.0 * MAX_BACKOFF_FACTOR


def test_a_reply_slower_than_the_timeout_gets_through_on_a_later_attempt():
    # a reply that needs 25 s (issue 21: a 64 KB chunk at 5 % loss) under a 10 s timeout:
    # a fixed timeout cancels it for ever; the backoff's third send waits long enough
    needed = 25.0
    attempts = next(a for a in range(10) if reply_deadline_s(10.0, a) >= needed)
    assert attempts == 2
    with pytest.raises(ValueError):
        reply_deadline_s(10.0, -1)
