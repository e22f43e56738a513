"""FL methods behind one registry: fedavg, fedprox, fedkl, fmarl, feddpr."""

from feddpr_agents.methods.registry import available_methods, get_method

__all__ = ["available_methods", "get_method"]
