"""Method name -> class. ``get_method`` raises ConfigError listing the allowed names."""

from __future__ import annotations

from feddpr_core.config import ConfigError

from feddpr_agents.methods.base import FLMethod
from feddpr_agents.methods.feddpr import FedDPR
from feddpr_agents.methods.fedavg import FedAvg
from feddpr_agents.methods.fedkl import FedKL
from feddpr_agents.methods.fedprox import FedProx
from feddpr_agents.methods.fmarl import FMARL

_METHODS: dict[str, type[FLMethod]] = {cls.name: cls for cls in
                                       (FedAvg, FedProx, FedKL, FMARL, FedDPR)}


def available_methods() -> list[str]:
    return sorted(_METHODS)


def get_method(name: str) -> type[FLMethod]:
    try:
        return _METHODS[name]
    except KeyError:
        raise ConfigError(f"invalid config value for 'method.name': {name!r} is not one of "
                          f"{available_methods()}") from None
