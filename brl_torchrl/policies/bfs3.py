"""BFS3: Bayesian forward search sparse sampling (Asmuth & Littman 2011)."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from brl_torchrl.beliefs.dirichlet import DirichletBelief

from ._base import BeliefReader, positive_int, random_argmax

__all__ = ["BFS3Policy"]


class BFS3Policy(TensorDictModuleBase):
    """Forward search sparse sampling (Walsh, Goschin & Littman 2010) in belief space.

    Nodes are hyper-states ``(s, counts)``. Expanding a node draws, for every action, ``C``
    (``branching``) next states from the posterior predictive of that node's belief — the belief is
    updated along every path, unlike BAMCP's root sampling. Each node keeps upper and lower bounds on
    its value (initially ``r_max`` / ``r_min`` times the discounted steps left to the depth ``D``);
    a trial descends along the action of highest upper bound and the child of largest
    ``(U − L)·multiplicity`` until depth ``D`` or until the bounds meet, then backs the bounds up.
    ``budget`` trials are run per real step (``K``); the real action maximises the lower bound.

    Runs of a batched env are searched in parallel over CPU cores (a numba kernel).

    Args:
        belief: the env's :class:`DirichletBelief`; rewards are known (``rewards [S, A, K]``).
        discount: γ; ``depth``: ``D``; ``branching``: ``C``; ``budget``: ``K``; ``seed``.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import chain
        >>> from brl_torchrl.policies import known_rewards
        >>> prior = chain(prior="tied")
        >>> belief = DirichletBelief.from_prior(prior)
        >>> env = TransformedEnv(TabularBAMDPEnv(prior, 2, seed=0), belief)
        >>> policy = BFS3Policy(belief, rewards=known_rewards(prior, belief), budget=20, seed=0)
        >>> env.rollout(3, policy)["action"].shape
        torch.Size([2, 3])
    """

    def __init__(self, belief: DirichletBelief, *, rewards: torch.Tensor, discount: float = 0.95,
                 depth: int = 10, branching: int = 5, budget: int = 100, seed: int | None = None,
                 action_key="action"):
        super().__init__()
        self.reader = BeliefReader(belief, "BFS3Policy")
        self.posterior = self.reader.posterior
        rewards = self.posterior.reward_table(rewards)
        if not 0 < discount <= 1:
            raise ValueError(f"discount must lie in (0, 1], got {discount}")
        self.depth = positive_int("depth", depth)
        self.branching = positive_int("branching", branching)
        self.budget = positive_int("budget", budget)
        self.discount = float(discount)
        self.register_buffer("_rewards", rewards.contiguous())
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(seed)
        self.in_keys = [self.reader.observation_key, self.reader.counts_key]
        self.out_keys = [action_key]
        self.action_key = action_key

    @torch.no_grad()
    def bounds(self, root: torch.Tensor, counts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Lower and upper bounds ``[B, A]`` on the root action values after ``budget`` trials."""
        from ._bfs3_numba import bfs3_search  # numba is imported only when searching

        b = self.posterior
        B = root.shape[0]
        seeds = torch.randint(0, 2**62, (B,), generator=self.generator).numpy()
        r = self._rewards[b.valid]
        out = bfs3_search(
            root.numpy().astype("int64"), counts.to(torch.float64).numpy(),
            b.prior_alpha.to(torch.float64).numpy(), b.group.numpy(), b.successors.numpy(),
            b.valid.numpy(), self._rewards.numpy(), self.branching, self.depth, self.budget,
            self.discount, float(r.min()), float(r.max()), seeds,
        )
        out = torch.from_numpy(out)
        return out[:, 0], out[:, 1]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        r = self.reader
        s = r.states(tensordict).cpu()
        lower, _ = self.bounds(s, r.counts(tensordict, s.numel()).cpu())
        r.write_action(tensordict, random_argmax(lower, self.generator), self.action_key)
        return tensordict
