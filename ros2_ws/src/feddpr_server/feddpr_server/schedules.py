"""Schedules of the global proximal coefficient mu_global(r), chosen by name.

``method.mu_global_schedule`` picks one of:

- ``linear`` — eq. (16): mu(r) = mu_init + min(r / R_anneal, 1) * (mu_final - mu_init).
- ``constant`` — mu(r) = mu_init (an ablation: no annealing).
- ``variance_adaptive`` — mu follows the spread of the clients' updates (the paper's
  future work; the rule and its rationale are in docs/server.md):
      s_r   = sum_j w_j ||theta_j - theta_bar||^2 / P         (after round r closes)
      e_r   = s_0 if r == 0 else beta * e_{r-1} + (1 - beta) * s_r
      mu_{r+1} = clip(mu_init * e_r / e_ref, mu_final, mu_init)
  where e_ref is the first positive smoothed spread (the spread under full coupling).

Every schedule answers ``mu_global(round)``, is fed ``observe_round(client_params,
num_samples)`` after each aggregation (a no-op for the deterministic ones) and round-trips
through ``state_dict()`` / ``load_state_dict()`` so a resumed run replays the same values.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol

import numpy as np

from .aggregation import weighted_spread


class ScheduleError(ValueError):
    """Unknown schedule name or a state dict that does not belong to this schedule."""


class MuGlobalSchedule(Protocol):
    name: str

    def mu_global(self, round_index: int) -> float: ...

    def observe_round(self, client_params: np.ndarray, num_samples: np.ndarray) -> None: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def _check_round(round_index: int) -> int:
    if isinstance(round_index, bool) or int(round_index) != round_index or round_index < 0:
        raise ScheduleError(f"round index must be an integer >= 0, got {round_index!r}")
    return int(round_index)


class _StatelessSchedule:
    """Shared plumbing of the schedules that depend on the round index only."""

    name = ""

    def observe_round(self, client_params: np.ndarray, num_samples: np.ndarray) -> None:
        return None  # deterministic: the uploads do not change the schedule

    def state_dict(self) -> dict[str, Any]:
        return {"name": self.name}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("name") != self.name:
            raise ScheduleError(f"state of schedule {state.get('name')!r} cannot be loaded "
                                f"into schedule {self.name!r}")


class LinearSchedule(_StatelessSchedule):
    """Eq. (16): linear from mu_init to mu_final over anneal_rounds, then flat."""

    name = "linear"

    def __init__(self, mu_init: float, mu_final: float, anneal_rounds: int) -> None:
        if anneal_rounds < 1:
            raise ScheduleError(f"anneal_rounds must be >= 1, got {anneal_rounds}")
        self.mu_init = float(mu_init)
        self.mu_final = float(mu_final)
        self.anneal_rounds = int(anneal_rounds)

    def mu_global(self, round_index: int) -> float:
        progress = min(_check_round(round_index) / self.anneal_rounds, 1.0)
        # Eq. (16) rearranged as an interpolation: exactly mu_init at r = 0 and exactly
        # mu_final from r = R_anneal on (mu_init + 1 * (final - init) can miss it by an ulp).
        return (1.0 - progress) * self.mu_init + progress * self.mu_final


class ConstantSchedule(_StatelessSchedule):
    """mu_global(r) = mu_init for every round."""

    name = "constant"

    def __init__(self, mu_init: float) -> None:
        self.mu_init = float(mu_init)

    def mu_global(self, round_index: int) -> float:
        _check_round(round_index)
        return self.mu_init


class VarianceAdaptiveSchedule:
    """mu_global proportional to the smoothed spread of client updates, clipped to [final, init].

    Round 0 uses mu_init. After round r closes, ``observe_round`` measures the spread s_r,
    smooths it with an EMA and sets mu for round r + 1. Values for rounds already decided are
    kept, so ``mu_global(r)`` for a past round is what that round used; a round not decided
    yet gets the latest decision.
    """

    name = "variance_adaptive"

    def __init__(self, mu_init: float, mu_final: float, ema_decay: float) -> None:
        if not 0 <= mu_final <= mu_init:
            raise ScheduleError(f"variance_adaptive needs 0 <= mu_final <= mu_init, got "
                                f"final={mu_final}, init={mu_init}")
        if not 0 <= ema_decay < 1:
            raise ScheduleError(f"ema_decay must be in [0, 1), got {ema_decay}")
        self.mu_init = float(mu_init)
        self.mu_final = float(mu_final)
        self.ema_decay = float(ema_decay)
        self._mu_by_round: list[float] = [self.mu_init]
        self._spread_ema: float | None = None
        self._reference: float | None = None
        self.last_spread: float | None = None

    def mu_global(self, round_index: int) -> float:
        r = _check_round(round_index)
        return self._mu_by_round[min(r, len(self._mu_by_round) - 1)]

    @property
    def rounds_observed(self) -> int:
        return len(self._mu_by_round) - 1

    def observe_round(self, client_params: np.ndarray, num_samples: np.ndarray) -> None:
        spread = weighted_spread(client_params, num_samples)
        if not np.isfinite(spread):
            raise ScheduleError(f"client-update spread is not finite ({spread})")
        self.last_spread = spread
        if self._spread_ema is None:
            self._spread_ema = spread
        else:
            self._spread_ema = self.ema_decay * self._spread_ema + (1 - self.ema_decay) * spread
        if self._reference is None and self._spread_ema > 0:
            # The first spread measured under full coupling (mu_init) is the yardstick.
            self._reference = self._spread_ema
        if self._reference is None:
            mu_next = self.mu_init  # no disagreement seen yet (e.g. one client): keep sharing
        else:
            ratio = self._spread_ema / self._reference
            mu_next = float(np.clip(self.mu_init * ratio, self.mu_final, self.mu_init))
        self._mu_by_round.append(mu_next)

    def state_dict(self) -> dict[str, Any]:
        return {"name": self.name, "mu_by_round": list(self._mu_by_round),
                "spread_ema": self._spread_ema, "reference": self._reference,
                "last_spread": self.last_spread}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("name") != self.name:
            raise ScheduleError(f"state of schedule {state.get('name')!r} cannot be loaded "
                                f"into schedule {self.name!r}")
        mu_by_round = [float(v) for v in state["mu_by_round"]]
        if not mu_by_round:
            raise ScheduleError("variance_adaptive state has an empty mu history")
        self._mu_by_round = mu_by_round
        self._spread_ema = None if state["spread_ema"] is None else float(state["spread_ema"])
        self._reference = None if state["reference"] is None else float(state["reference"])
        self.last_spread = (None if state.get("last_spread") is None
                            else float(state["last_spread"]))


# name -> factory(method_cfg); register new schedules here (or via register_schedule).
_REGISTRY: dict[str, Callable[[Any], MuGlobalSchedule]] = {
    "linear": lambda m: LinearSchedule(m.mu_global_init, m.mu_global_final, m.anneal_rounds),
    "constant": lambda m: ConstantSchedule(m.mu_global_init),
    "variance_adaptive": lambda m: VarianceAdaptiveSchedule(
        m.mu_global_init, m.mu_global_final, m.mu_global_spread_ema),
}


def register_schedule(name: str, factory: Callable[[Any], MuGlobalSchedule]) -> None:
    """Add a schedule under ``name``; ``factory`` takes a MethodConfig."""
    if name in _REGISTRY:
        raise ScheduleError(f"schedule {name!r} is already registered")
    _REGISTRY[name] = factory


def available_schedules() -> tuple[str, ...]:
    return tuple(sorted(_REGISTRY))


def make_schedule(method_cfg: Any) -> MuGlobalSchedule:
    """Build the schedule named by ``method_cfg.mu_global_schedule`` from its coefficients."""
    name = method_cfg.mu_global_schedule
    if name not in _REGISTRY:
        raise ScheduleError(f"unknown mu_global schedule {name!r}; available: "
                            f"{list(available_schedules())}")
    return _REGISTRY[name](method_cfg)
