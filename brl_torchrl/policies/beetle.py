"""The BEETLE policy: act on the α-functions of a solved :class:`BeetleSolver`."""
from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from brl_torchrl.planning.beetle import BeetleSolver

__all__ = ["BeetlePolicy"]


class BeetlePolicy(TensorDictModuleBase):
    """Pick the action of the best α-function at each sub-env's hyper-state ``(s, counts)``
    (Poupart et al. 2006). The solver runs once, offline: pass a solved one, or it is solved at
    the first call; acting costs one dot product per α-function of the current state.

    Example:
        >>> from torchrl.envs import TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import chain
        >>> from brl_torchrl.beliefs import DirichletBelief
        >>> from brl_torchrl.policies import known_rewards
        >>> prior = chain(prior="tied"); belief = DirichletBelief.from_prior(prior)
        >>> env = TransformedEnv(TabularBAMDPEnv(prior, 2, seed=0), belief)
        >>> solver = BeetleSolver(belief, known_rewards(prior, belief), num_points=20,
        ...                       num_iterations=5, seed=0).solve()
        >>> env.rollout(3, BeetlePolicy(solver))["action"].shape
        torch.Size([2, 3])
    """

    def __init__(self, solver: BeetleSolver, action_key="action"):
        super().__init__()
        if not isinstance(solver, BeetleSolver):
            raise TypeError(f"solver must be a BeetleSolver, got {type(solver).__name__}")
        self.solver = solver
        b = solver.b
        self.in_keys, self.out_keys = [b.observation_key, b.counts_key], [action_key]
        self.action_key = action_key

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.solver.solved:
            self.solver.solve()
        b = self.solver.b
        batch = tensordict.batch_size
        s = b.state_index(tensordict.get(b.observation_key)).reshape(-1).cpu()
        counts = tensordict.get(b.counts_key).reshape(s.numel(), b.num_groups, b.num_outcomes).cpu()
        action = self.solver.act(s, counts)
        tensordict.set(self.action_key, b.encode_action(action, batch, tensordict.device))
        return tensordict
