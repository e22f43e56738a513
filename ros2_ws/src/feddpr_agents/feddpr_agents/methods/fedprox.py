"""FedProx: PPO-Penalty + mu/2 ||theta - theta_global||^2 with a fixed mu (method.fedprox_mu)."""

from feddpr_agents.methods.base import FLMethod, MinibatchContext


class FedProx(FLMethod):
    name = "fedprox"
    policy_objective = "penalty"

    def proximal_anchors(self, ctx: MinibatchContext):
        return [(self.cfg.method.fedprox_mu, ctx.theta_global)]
