"""The BEETLE policy: act on the α-functions of a solved :class:`BeetleSolver`."""
from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from brl_torchrl.beliefs.dirichlet import DirichletBelief
from brl_torchrl.planning import BeetleSolver

from ._base import BeliefReader

__all__ = ["BeetlePolicy"]


class BeetlePolicy(TensorDictModuleBase):
    """Pick the action of the best α-function at each sub-env's hyper-state ``(s, counts)``
    (Poupart et al. 2006). The solver runs once, offline: pass a solved one, or it is solved at
    the first call; acting costs one dot product per α-function of the current state.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import chain
        >>> from brl_torchrl.beliefs import DirichletBelief
        >>> from brl_torchrl.planning import BeetleSolver
        >>> from brl_torchrl.policies import known_rewards
        >>> prior = chain(prior="tied"); belief = DirichletBelief.from_prior(prior)
        >>> env = TransformedEnv(TabularBAMDPEnv(prior, 2, seed=0), belief)
        >>> solver = BeetleSolver(belief.posterior, known_rewards(prior, belief), num_points=20,
        ...                       num_iterations=5, seed=0).solve()
        >>> env.rollout(3, BeetlePolicy(solver, belief))["action"].shape
        torch.Size([2, 3])
    """

    def __init__(self, solver: BeetleSolver, belief: DirichletBelief, action_key="action"):
        super().__init__()
        if not isinstance(solver, BeetleSolver):
            raise TypeError(f"solver must be a BeetleSolver, got {type(solver).__name__}")
        self.solver = solver
        self.reader = BeliefReader(belief, "BeetlePolicy")
        if self.reader.posterior is not solver.posterior:
            raise ValueError("BeetlePolicy: the solver was built on another posterior than the belief's "
                             "(build it with BeetleSolver(belief.posterior, ...))")
        self.in_keys, self.out_keys = [self.reader.observation_key, self.reader.counts_key], [action_key]
        self.action_key = action_key

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.solver.solved:
            self.solver.solve()
        r = self.reader
        s = r.states(tensordict).cpu()
        r.write_action(tensordict, self.solver.act(s, r.counts(tensordict, s.numel()).cpu()), self.action_key)
        return tensordict
