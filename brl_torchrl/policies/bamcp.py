"""BAMCP: Bayes-adaptive Monte-Carlo planning (Guez, Silver & Dayan 2012), batched over runs.

Each real step grows a UCT search tree over histories from the current hyper-state. Every
simulation draws one MDP from the posterior at the root (*root sampling*) -- lazily, one parameter
group the first time the simulation needs it -- and follows it: in the tree, actions maximise
``Q(h, a) + c √(log N(h) / N(h, a))``; below the tree, a rollout policy (ε-greedy on a Q-function
learnt by Q-learning from the real transitions) runs to the depth bound ``d`` with ``γ^d < ε_d``.
One node is added per simulation; returns are backed up along the tree path.

The search of all ``B`` runs of a batched env advances in lockstep in torch: one tensor op serves
every run, so the cost of a simulation step is shared by the batch. Trees are not reused between
real steps (each step starts a fresh tree from the new root).
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import OneHot

from brl_torchrl.beliefs.dirichlet import DirichletBelief

from .model_based import random_argmax

__all__ = ["BAMCPPolicy", "depth_bound"]


def depth_bound(discount: float, epsilon: float) -> int:
    """Smallest ``d`` with ``γ^d < ε``: deeper rewards change values by less than ``ε·r_max/(1-γ)``."""
    if not 0 < discount < 1:
        raise ValueError(f"a depth bound from γ needs 0 < γ < 1, got {discount}; give max_depth instead")
    if not 0 < epsilon < 1:
        raise ValueError(f"depth_epsilon must lie in (0, 1), got {epsilon}")
    return max(1, math.ceil(math.log(epsilon) / math.log(discount)))


def _positive_int(name, v):
    if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
        raise ValueError(f"{name} must be a positive integer, got {v!r}")
    return v


class BAMCPPolicy(TensorDictModuleBase):
    """BAMCP over a :class:`DirichletBelief` (tabular transitions, known rewards).

    Args:
        belief: the env's belief transform (structure, pseudo-counts, statistics).
        rewards: known mean rewards ``[S, A, K]`` on ``belief.successors``.
        discount: γ of the planning problem.
        num_simulations: simulations per real step (the budget).
        exploration: UCT constant ``c``.
        max_depth: simulation depth; default :func:`depth_bound` ``(γ, depth_epsilon)``.
        rollout_epsilon: ε of the ε-greedy rollout policy.
        rollout_lr: step size of the rollout policy's Q-learning on real transitions.
        lazy_sampling: sample a group's parameters only when a simulation first needs them
            (``False``: the whole model at the start of each simulation; same distribution).
        seed: seed of the policy's generator.

    Example:
        >>> from torchrl.envs import TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import chain
        >>> from brl_torchrl.policies import known_rewards
        >>> prior = chain(prior="tied")
        >>> belief = DirichletBelief.from_prior(prior)
        >>> env = TransformedEnv(TabularBAMDPEnv(prior, 4, seed=0), belief)
        >>> policy = BAMCPPolicy(belief, rewards=known_rewards(prior, belief), num_simulations=50, seed=0)
        >>> env.rollout(3, policy)["action"].shape
        torch.Size([4, 3])
    """

    def __init__(self, belief: DirichletBelief, *, rewards: torch.Tensor, discount: float = 0.95,
                 num_simulations: int = 1000, exploration: float = 3.0, max_depth: int | None = None,
                 depth_epsilon: float = 0.01, rollout_epsilon: float = 0.5, rollout_lr: float = 0.1,
                 lazy_sampling: bool = True, seed: int | None = None, action_key="action"):
        super().__init__()
        if not isinstance(belief, DirichletBelief) or not belief._built:
            raise ValueError("belief must be a DirichletBelief attached to an env (or built with sizes)")
        if belief.reward_model != "none" and rewards is None:
            raise ValueError("BAMCP plans with known rewards: pass rewards=known_rewards(prior, belief)")
        S, A, K = belief.successors.shape
        rewards = torch.as_tensor(rewards, dtype=torch.float64)
        if rewards.shape == (S, A):
            rewards = rewards.unsqueeze(-1).expand(S, A, K)
        if rewards.shape != (S, A, K):
            raise ValueError(f"rewards must be [S, A] or [S, A, K] = [{S}, {A}, {K}], got {tuple(rewards.shape)}")
        self.num_simulations = _positive_int("num_simulations", num_simulations)
        if max_depth is None:
            max_depth = depth_bound(discount, depth_epsilon)
        self.max_depth = _positive_int("max_depth", max_depth)
        if not 0 < discount <= 1:
            raise ValueError(f"discount must lie in (0, 1], got {discount}")
        if not exploration >= 0:
            raise ValueError(f"exploration must be >= 0, got {exploration}")
        if not 0 <= rollout_epsilon <= 1:
            raise ValueError(f"rollout_epsilon must lie in [0, 1], got {rollout_epsilon}")
        self.belief = [belief]
        self.discount, self.c = float(discount), float(exploration)
        self.rollout_epsilon, self.rollout_lr = float(rollout_epsilon), float(rollout_lr)
        self.lazy = bool(lazy_sampling)
        self.register_buffer("_rewards", rewards)
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(seed)
        self.in_keys = [belief.observation_key, belief.counts_key]
        self.out_keys = [action_key]
        self.action_key = action_key
        self._q_rollout = None
        self._prev = None
        self.simulations_run = 0

    # ------------------------------------------------------------------ rollout policy
    def _learn_rollout(self, td, s_now, batch_n):
        b = self.belief[0]
        S, A = b.num_states, b.num_actions
        if self._q_rollout is None or self._q_rollout.shape[0] != batch_n:
            self._q_rollout = torch.zeros(batch_n, S, A, dtype=torch.float64)
            self._prev = None
        if self._prev is None:
            return
        s, a = self._prev
        key = "final_observation" if "final_observation" in td.keys() else b.observation_key
        s2 = b.state_index(td.get(key)).reshape(-1)
        k = b._outcome[s, a, s2].clamp_min(0)
        r = self._rewards[s, a, k]
        runs = torch.arange(batch_n)
        target = r + self.discount * self._q_rollout[runs, s_now].max(-1).values
        q = self._q_rollout[runs, s, a]
        self._q_rollout[runs, s, a] = q + self.rollout_lr * (target - q)

    def _terminal(self, S):
        """Absorbing states of the env (simulations stop there), if the env declares them."""
        parent = self.belief[0].parent
        base = getattr(parent, "base_env", None)
        term = getattr(base, "_terminal", None)
        return term.cpu() if term is not None else torch.zeros(S, dtype=torch.bool)

    # ------------------------------------------------------------------ search
    @torch.no_grad()
    def search(self, root: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
        """Root action values ``[B, A]`` (mean simulated returns) after ``num_simulations``."""
        b = self.belief[0]
        B = root.shape[0]
        S, A, K = b.successors.shape
        G = b.num_groups
        M, D = self.num_simulations + 1, self.max_depth
        gen, gamma = self.generator, self.discount
        runs = torch.arange(B)
        alpha = b.posterior_alpha(counts.to(torch.float64))  # [B, G, K], 0 = impossible
        group, succ, valid = b._group, b.successors, b._valid
        terminal = self._terminal(S)
        # tree
        children = torch.full((B, M, A, S), -1, dtype=torch.long)
        visits = torch.zeros(B, M)
        n_sa = torch.zeros(B, M, A)
        q_sum = torch.zeros(B, M, A, dtype=torch.float64)
        n_nodes = torch.ones(B, dtype=torch.long)
        if self._q_rollout is None or self._q_rollout.shape[0] != B:
            self._q_rollout, self._prev = torch.zeros(B, S, A, dtype=torch.float64), None
        q_ro = self._q_rollout
        for _ in range(self.num_simulations):
            if self.lazy:
                theta = torch.zeros(B, G, K, dtype=torch.float64)
                sampled = torch.zeros(B, G, dtype=torch.bool)
            else:
                g_all = torch._standard_gamma(alpha.clamp_min(1e-30), generator=gen) * (alpha > 0)
                theta = g_all / g_all.sum(-1, keepdim=True)
            node = torch.zeros(B, dtype=torch.long)  # -1: below the tree (rollout)
            s = root.clone()
            alive = torch.ones(B, dtype=torch.bool)
            path_node = torch.full((B, D), -1, dtype=torch.long)
            path_act = torch.zeros(B, D, dtype=torch.long)
            rew = torch.zeros(B, D, dtype=torch.float64)
            for t in range(D):
                in_tree = node >= 0
                nd = node.clamp_min(0)
                # UCT in the tree, ε-greedy rollout below it
                na = n_sa[runs, nd]
                n_tot = visits[runs, nd].clamp_min(1).unsqueeze(-1)
                ucb = q_sum[runs, nd] / na.clamp_min(1) + self.c * torch.sqrt(torch.log(n_tot) / na.clamp_min(1))
                ucb = torch.where(na == 0, torch.full((), math.inf, dtype=ucb.dtype), ucb)
                a_tree = random_argmax(ucb, gen)
                greedy = random_argmax(q_ro[runs, s], gen)
                explore = torch.rand(B, generator=gen) < self.rollout_epsilon
                a_ro = torch.where(explore, torch.randint(A, (B,), generator=gen), greedy)
                a = torch.where(in_tree, a_tree, a_ro)
                # the sampled model, drawn lazily group by group
                g = group[s, a]
                if self.lazy:
                    need = ~sampled[runs, g]
                    if bool(need.any()):
                        row = alpha[runs, g]
                        draw = torch._standard_gamma(row.clamp_min(1e-30), generator=gen) * (row > 0)
                        draw = draw / draw.sum(-1, keepdim=True)
                        theta[runs, g] = torch.where(need.unsqueeze(-1), draw, theta[runs, g])
                        sampled[runs, g] = True
                p = theta[runs, g] * valid[s, a]
                cdf = p.cumsum(-1)
                u = torch.rand(B, 1, generator=gen, dtype=torch.float64) * cdf[:, -1:]
                k = (u > cdf).sum(-1).clamp_max(K - 1)
                s2 = succ[s, a, k]
                rew[:, t] = torch.where(alive, self._rewards[s, a, k], torch.zeros((), dtype=torch.float64))
                path_node[:, t] = torch.where(alive & in_tree, node, torch.full_like(node, -1))
                path_act[:, t] = a
                # expand: the first step that leaves the tree adds its child
                child = children[runs, nd, a, s2]
                expand = alive & in_tree & (child < 0)
                if bool(expand.any()):
                    new = n_nodes.clone()
                    idx = expand.nonzero().squeeze(-1)
                    children[idx, nd[idx], a[idx], s2[idx]] = new[idx]
                    visits[idx, new[idx]] += 1
                    n_nodes = n_nodes + expand.long()
                node = torch.where(in_tree & ~expand, child, torch.full_like(node, -1))
                alive = alive & ~terminal[s2]
                s = s2
            # back up the discounted returns along the tree path
            ret = torch.zeros(B, dtype=torch.float64)
            returns = torch.zeros(B, D, dtype=torch.float64)
            for t in range(D - 1, -1, -1):
                ret = rew[:, t] + gamma * ret
                returns[:, t] = ret
            on = path_node >= 0
            if bool(on.any()):
                bi = runs.unsqueeze(-1).expand(B, D)[on]
                ni, ai = path_node[on], path_act[on]
                visits.index_put_((bi, ni), torch.ones_like(ni, dtype=visits.dtype), accumulate=True)
                n_sa.index_put_((bi, ni, ai), torch.ones_like(ni, dtype=n_sa.dtype), accumulate=True)
                q_sum.index_put_((bi, ni, ai), returns[on], accumulate=True)
        self.simulations_run += self.num_simulations * B
        q_root = q_sum[:, 0] / n_sa[:, 0].clamp_min(1)
        return torch.where(n_sa[:, 0] > 0, q_root, torch.full((), -math.inf, dtype=q_root.dtype))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        b = self.belief[0]
        batch = tensordict.batch_size
        s = b.state_index(tensordict.get(b.observation_key)).reshape(-1).cpu()
        n = s.numel()
        counts = tensordict.get(b.counts_key).reshape(n, b.num_groups, b.num_outcomes).cpu()
        self._learn_rollout(tensordict, s, n)
        q = self.search(s, counts)
        action = random_argmax(q, self.generator)
        self._prev = (s, action)
        spec = b._act_spec
        if isinstance(spec, OneHot):
            out = torch.nn.functional.one_hot(action, b.num_actions).to(spec.dtype).reshape(*batch, -1)
        else:
            out = action.reshape(batch)
        device = tensordict.device
        tensordict.set(self.action_key, out.to(device) if device is not None else out)
        return tensordict
