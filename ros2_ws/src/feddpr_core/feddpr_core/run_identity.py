"""One run, one server: the run id every node follows.

The server of a run has an id (16 hex digits, ``<run>/run_id``); it sends it on
``round_status``, with every model and, through the sim, on every fleet observation. A node
follows one run: the one named by its ``run_id`` parameter (the launcher names it to every
node it starts), else the first it hears of. Messages of any other run are ignored, so a
second server on the domain, or a stale one on a finished run directory, can neither end
the run nor feed it models.
"""

from __future__ import annotations

import secrets

RUN_ID_HEX_DIGITS = 16


def new_run_id() -> str:
    """Return a fresh random run id."""
    return secrets.token_hex(RUN_ID_HEX_DIGITS // 2)


def is_run_id(text: str) -> bool:
    return len(text) == RUN_ID_HEX_DIGITS and all(c in "0123456789abcdef" for c in text)


def run_id_problem(value) -> str | None:
    """Why ``value`` is not a node's ``run_id`` parameter (None: it is)."""
    if value == "" or (isinstance(value, str) and is_run_id(value)):
        return None
    return (f"{value!r} is not a run id ({RUN_ID_HEX_DIGITS} hex digits, as in <run>/run_id); "
            "'' follows the first server heard")


def ros_argument(run_id: str) -> str:
    """``run_id:=...`` for ``--ros-args -p``, quoted so YAML keeps an all-digit id a string."""
    return f"run_id:='{run_id}'"


class RunFollower:
    """Which run's messages a node takes: ``follows(msg.run_id)``.

    ``run_id`` '' follows the first run heard; until then, and only then, a message without
    a run id (a server that does not say) is taken too.
    """

    def __init__(self, run_id: str = ""):
        self.run_id = run_id
        self._foreign_seen: set[str] = set()

    def follows(self, run_id: str) -> bool:
        if not self.run_id and run_id:
            self.run_id = run_id
        return run_id == self.run_id

    def contradicts(self, run_id: str) -> bool:
        """Return True for another run's id.

        '' (a sender that has not heard its server yet) does not contradict, nor does
        anything before this node follows a run; neither pins the run.
        """
        return bool(self.run_id and run_id and run_id != self.run_id)

    def newly_foreign(self, run_id: str) -> bool:
        """Return True the first time a foreign ``run_id`` is seen (to say it once)."""
        if run_id in self._foreign_seen:
            return False
        self._foreign_seen.add(run_id)
        return True

    def refusal(self, run_id: str, what: str) -> str:
        """Return the log line for a foreign message, once per foreign run ('' after)."""
        if not self.newly_foreign(run_id):
            return ""
        return (f"ignoring {what} of another run (run id {run_id or 'none'}; this node "
                f"follows {self.run_id}): a second server or sim on this domain?")
