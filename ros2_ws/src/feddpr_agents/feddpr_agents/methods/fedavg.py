"""FedAvg: plain PPO-Penalty locally, no FL constraint."""

from feddpr_agents.methods.base import FLMethod


class FedAvg(FLMethod):
    name = "fedavg"
    policy_objective = "penalty"
