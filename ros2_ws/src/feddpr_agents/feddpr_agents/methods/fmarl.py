"""FMARL: PPO-Clip with decay-based gradient descent.

The k-th SGD step of a round (k = 0, 1, ... counted over all I local iterations, reset when
a round starts) is scaled by lambda_dc^k, lambda_dc = method.fmarl_decay.
"""

from feddpr_agents.methods.base import FLMethod


class FMARL(FLMethod):
    name = "fmarl"
    policy_objective = "clip"

    def step_scale(self, step_in_round: int) -> float:
        return float(self.cfg.method.fmarl_decay) ** step_in_round
