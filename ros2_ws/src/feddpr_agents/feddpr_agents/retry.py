"""How long an agent's service call waits for its reply before it is sent again (ROS-free).

The first send waits ``server_timeout_s``; each resend of the same call waits twice as long
as the one before, up to ``MAX_BACKOFF_FACTOR`` times the timeout. A reply that is merely
slow (a 64 KB chunk crossing a lossy link needs many IP fragments to arrive) then gets the
time it needs, where cancel-and-resend at a fixed interval could never finish one.
"""

MAX_BACKOFF_FACTOR = 8


def reply_deadline_s(timeout_s: float, attempt: int) -> float:
    """Return the seconds the ``attempt``-th send (0 = the first) waits for its reply."""
    if attempt < 0:
        raise ValueError(f"attempt is >= 0, got {attempt}")
    return timeout_s * min(2 ** attempt, MAX_BACKOFF_FACTOR)
