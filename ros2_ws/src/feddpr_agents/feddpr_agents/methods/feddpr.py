"""FedDPR (eq. 17): PPO-Penalty plus a local and a global proximal term.

The loss is PPO-Penalty + mu_local/2 ||theta - theta_old||^2
+ mu_global(r)/2 ||theta - theta_global||^2.

theta_old is the model before the current local iteration; mu_global(r) is scheduled by the
server (feddpr_server.schedules) and arrives with the global model in ``start_round``.
"""

from feddpr_agents.methods.base import FLMethod, MinibatchContext


class FedDPR(FLMethod):
    name = "feddpr"
    policy_objective = "penalty"

    def proximal_anchors(self, ctx: MinibatchContext):
        return [(self.cfg.method.mu_local, ctx.theta_old), (self.mu_global, ctx.theta_global)]
