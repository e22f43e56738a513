"""The lockstep barrier of the sim node: when the world may take its next step (ROS-free).

The sim node (``sim_node.SimNode``) opens a step when it publishes it, hands every incoming
action to ``accept``, tells the barrier which agents are on the graph (``set_alive``) and
asks ``decide`` whether to step now; it performs what comes back (the world step, the logs).
Time is passed in, never read here, so every rule is testable with plain numbers:

- the first episode starts only once every agent is on the graph (no UAV starts hovering);
- a step is taken when every live agent has answered it, or, past the step deadline (only
  mid-episode: at step 0 agents may be training or waiting on the server), with whoever
  answered; a UAV that did not answer hovers and is reported inactive;
- with nobody on the graph and no answer, nothing steps (no racing through an empty episode);
- in lockstep mode an action counts only for the open (episode, step); in real-time mode
  every valid action is held until the next one, whatever step it names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Advance:
    """Step now.

    ``active`` rows answered (the others hover); ``late`` rows missed the deadline.
    """

    active: np.ndarray
    late: np.ndarray


@dataclass(frozen=True)
class Stall:
    """The lockstep has waited ``waited_s`` for ``rows``.

    For their agents to appear on the graph (``appearing``), or for live agents to answer.
    """

    waited_s: float
    rows: np.ndarray
    appearing: bool


class LockstepBarrier:
    """Actions of the open step, who is live, and the decisions that follow from them."""

    def __init__(self, num_uavs: int, lockstep: bool, now: float):
        self.lockstep = lockstep
        self.pending = np.zeros((num_uavs, 2), dtype=np.float32)   # actions for the step
        self.has_action = np.zeros(num_uavs, dtype=bool)
        self.alive = np.zeros(num_uavs, dtype=bool)
        self.started = not lockstep
        self.key = (0, 0)                  # the open (episode, step)
        self.opened_at = now
        self._stall_warned_at = -math.inf

    # ---------------------------------------------------------------- the open step
    def open(self, episode: int, step: int, now: float) -> None:
        """Open the step just published: answers for it are what counts from now on."""
        self.key = (episode, step)
        self.opened_at = now

    def reset(self) -> None:
        """Start an episode: nothing is held from the last one."""
        self.has_action[:] = False
        self.pending[:] = 0.0

    def accept(self, rows: np.ndarray, episode: int, step: int,
               actions: np.ndarray) -> tuple[np.ndarray, str | None]:
        """Take the actions (n, 2) of UAV rows ``rows``, answers to (episode, step).

        Returns the rows whose non-finite actions were refused, and "stale step" when the
        whole message was (lockstep, not the open step). Actions are clipped to [-1, 1].
        """
        if self.lockstep and (episode, step) != self.key:
            return rows, "stale step"
        finite = np.isfinite(actions).all(axis=1)
        self.pending[rows[finite]] = np.clip(actions[finite], -1.0, 1.0)
        self.has_action[rows[finite]] = True
        return rows[~finite], None

    def taken(self) -> np.ndarray:
        """Return the actions the step is taken with, and close it.

        In lockstep the next step starts empty; in real time each UAV keeps its last action.
        """
        actions = self.pending.copy() if self.lockstep else self.pending
        self.has_action[:] = False
        if self.lockstep:
            self.pending[:] = 0.0
        return actions

    # ---------------------------------------------------------------- liveness, decisions
    def set_alive(self, alive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Record which agents are on the graph; return the rows (back, gone).

        Changes since the last call count once the run has started (before, agents arriving
        are no news).
        """
        alive = np.asarray(alive, dtype=bool)
        changed = alive != self.alive
        back = np.flatnonzero(changed & alive) if self.started else np.array([], dtype=int)
        gone = np.flatnonzero(changed & ~alive) if self.started else np.array([], dtype=int)
        self.alive = alive
        return back, gone

    def deadline_passed(self, step_index: int, now: float, deadline_s: float) -> bool:
        """Whether the open step is past its deadline (mid-episode only)."""
        return step_index > 0 and now - self.opened_at > deadline_s

    def decide(self, deadline_passed: bool = False) -> Advance | None:
        """Step now (an Advance), or wait (None)."""
        if not self.started:
            if not self.alive.all():
                return None
            self.started = True
        if not self.alive.any() and not self.has_action.any():
            return None
        waiting = self.alive & ~self.has_action
        if waiting.any() and not deadline_passed:
            return None
        late = np.flatnonzero(waiting) if deadline_passed else np.array([], dtype=int)
        return Advance(active=self.has_action.copy(), late=late)

    def stall(self, now: float, warning_s: float) -> Stall | None:
        """Return whom the open step has waited for, once it has waited ``warning_s``.

        And again every ``warning_s`` after; None otherwise, or when nobody is to blame.
        """
        waited = now - self.opened_at
        if waited < warning_s or now - self._stall_warned_at < warning_s:
            return None
        self._stall_warned_at = now
        if not self.started:
            return Stall(waited, np.flatnonzero(~self.alive), appearing=True)
        silent = np.flatnonzero(self.alive & ~self.has_action)
        return Stall(waited, silent, appearing=False) if silent.size else None
