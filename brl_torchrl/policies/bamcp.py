"""BAMCP: Bayes-adaptive Monte-Carlo planning (Guez, Silver & Dayan 2012), batched over runs.

Each real step grows a UCT search tree over histories from the current hyper-state. Every
simulation draws one MDP from the posterior at the root (*root sampling*) -- lazily, one parameter
group the first time the simulation needs it -- and follows it: in the tree, actions maximise
``Q(h, a) + c √(log N(h) / N(h, a))``; below the tree, a rollout policy (ε-greedy on a Q-function
learnt by Q-learning from the real transitions) runs to the depth bound ``d`` with ``γ^d < ε_d``.
One node is added per simulation; returns are backed up along the tree path.

The search of all ``B`` runs of a batched env advances in lockstep in torch: one tensor op serves
every run (and ``parallel_simulations`` simulations per run), so the cost of a simulation step is
shared by the batch. Trees are not reused between real steps (each step starts a fresh tree from
the new root); reusing the subtree of the real transition would save simulations but is not done.
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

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


def _numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def _argmax_with_noise(q: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """argmax with ties (within 1e-9 relative, or equal infinities) broken by ``noise``."""
    best = q.max(-1, keepdim=True).values
    floor = torch.where(torch.isinf(best), best, best - 1e-9 * (1 + best.abs()))
    return torch.where(q >= floor, noise + 1, noise).argmax(-1)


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
        parallel_simulations: ``P`` simulations per run advance together on the run's tree, which
            is updated after each group of ``P`` (batch MCTS: ``P = 1`` is sequential BAMCP; larger
            ``P`` trades statistics that are up to ``P - 1`` simulations stale for throughput).
        backend: ``"numba"`` (a compiled sequential search per run, runs in parallel over cores; the
            default when numba is installed), ``"torch"`` (lockstep tensor search over runs), or
            ``"auto"``.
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
                 lazy_sampling: bool = True, parallel_simulations: int = 1, backend: str = "auto",
                 seed: int | None = None, action_key="action"):
        super().__init__()
        if not isinstance(belief, DirichletBelief) or not belief._built:
            raise ValueError("belief must be a DirichletBelief attached to an env (or built with sizes)")
        if belief.reward_model != "none" and rewards is None:
            raise ValueError("BAMCP plans with known rewards: pass rewards=known_rewards(prior, belief)")
        rewards = belief.reward_table(rewards)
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
        self.parallel = _positive_int("parallel_simulations", parallel_simulations)
        if backend not in ("auto", "numba", "torch"):
            raise ValueError(f"backend must be 'auto', 'numba' or 'torch', got {backend!r}")
        if backend == "auto":
            backend = "numba" if _numba_available() else "torch"
        if backend == "numba" and not _numba_available():
            raise ValueError("backend='numba' needs the numba package")
        if backend == "numba" and (not self.lazy or self.parallel != 1):
            raise ValueError("the numba backend runs sequential simulations with lazy sampling: "
                             "use backend='torch' for lazy_sampling=False or parallel_simulations > 1")
        self.backend = backend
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
        """Root action values ``[B, A]`` (mean simulated returns) after the simulation budget."""
        if self.backend == "numba":
            return self._search_numba(root, counts)
        return self._search_torch(root, counts)

    def _search_numba(self, root, counts):
        from ._bamcp_numba import bamcp_search

        b = self.belief[0]
        B = root.shape[0]
        S, A, _ = b.successors.shape
        if self._q_rollout is None or self._q_rollout.shape[0] != B:
            self._q_rollout, self._prev = torch.zeros(B, S, A, dtype=torch.float64), None
        alpha = b.posterior_alpha(counts.to(torch.float64)).numpy()
        seeds = torch.randint(0, 2**62, (B,), generator=self.generator).numpy()
        q = bamcp_search(
            root.numpy().astype("int64"), alpha, b._group.numpy(), b.successors.numpy(),
            b._valid.numpy(), self._rewards.numpy(), self._terminal(S).numpy(),
            self._q_rollout.numpy(), self.num_simulations, self.max_depth, self.discount, self.c,
            self.rollout_epsilon, seeds,
        )
        self.simulations_run += self.num_simulations * B
        return torch.from_numpy(q)

    def _search_torch(self, root: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
        b = self.belief[0]
        B = root.shape[0]
        S, A, K = b.successors.shape
        G = b.num_groups
        P = self.parallel
        rounds = -(-self.num_simulations // P)
        M, D = rounds * P + 1, self.max_depth
        gen, gamma = self.generator, self.discount
        E = B * P  # simulation slots: P per run, sharing the run's tree
        runs = torch.arange(B).repeat_interleave(P)
        alpha = b.posterior_alpha(counts.to(torch.float64))[runs]  # [E, G, K], 0 = impossible
        group, succ, valid = b._group, b.successors, b._valid
        terminal = self._terminal(S)
        children = torch.full((B, M, A, S), -1, dtype=torch.long)
        visits = torch.zeros(B, M)
        n_sa = torch.zeros(B, M, A)
        q_sum = torch.zeros(B, M, A)
        n_nodes = torch.ones(B, dtype=torch.long)
        if self._q_rollout is None or self._q_rollout.shape[0] != B:
            self._q_rollout, self._prev = torch.zeros(B, S, A, dtype=torch.float64), None
        q_ro = self._q_rollout[runs]
        zero = torch.zeros((), dtype=torch.float64)
        inf = torch.full((), math.inf)
        minus_one = torch.full((E,), -1, dtype=torch.long)
        # flat views and offsets: advanced indexing with several index tensors is slow in torch
        base_node = runs * M
        base_ro = torch.arange(E) * S
        base_g = torch.arange(E) * G
        n_sa_v, q_sum_v = n_sa.view(B * M, A), q_sum.view(B * M, A)
        visits_v, children_v = visits.view(-1), children.view(-1)
        q_ro_v = q_ro.reshape(E * S, A)
        group_v, valid_v = group.reshape(-1), valid.reshape(S * A, K).to(torch.float64)
        succ_v, rewards_v = succ.reshape(-1), self._rewards.reshape(-1)
        for _ in range(rounds):
            if self.lazy:
                theta = torch.zeros(E, G, K, dtype=torch.float64)
                sampled = torch.zeros(E, G, dtype=torch.bool)
            else:
                g_all = torch._standard_gamma(alpha.clamp_min(1e-30), generator=gen) * (alpha > 0)
                theta = (g_all / g_all.sum(-1, keepdim=True)).contiguous()
            node = torch.zeros(E, dtype=torch.long)  # -1: below the tree (rollout)
            s = root[runs].clone()
            alive = torch.ones(E, dtype=torch.bool)
            # the round's randomness in a few large draws: tie-break noise, ε coins, actions, uniforms
            tie = torch.rand(D, 2, E, A, generator=gen)
            coin = torch.rand(D, E, generator=gen) < self.rollout_epsilon
            rand_a = torch.randint(A, (D, E), generator=gen)
            unif = torch.rand(D, E, 1, generator=gen, dtype=torch.float64)
            path_node = torch.full((E, D), -1, dtype=torch.long)
            path_act = torch.zeros(E, D, dtype=torch.long)
            rew = torch.zeros(E, D, dtype=torch.float64)
            for t in range(D):
                in_tree = node >= 0
                nd = node.clamp_min(0)
                flat_node = base_node + nd  # run * M + node
                # UCT in the tree, ε-greedy rollout below it
                na = n_sa_v.index_select(0, flat_node)
                n_tot = visits_v.take(flat_node).clamp_min(1).unsqueeze(-1)
                mean = q_sum_v.index_select(0, flat_node) / na.clamp_min(1)
                ucb = mean + self.c * torch.sqrt(torch.log(n_tot) / na.clamp_min(1))
                ucb = torch.where(na == 0, inf, ucb)
                a_tree = _argmax_with_noise(ucb, tie[t, 0])
                greedy = _argmax_with_noise(q_ro_v.index_select(0, base_ro + s), tie[t, 1])
                a_ro = torch.where(coin[t], rand_a[t], greedy)
                a = torch.where(in_tree, a_tree, a_ro)
                sa = s * A + a
                g = group_v.take(sa)
                # the sampled model, drawn lazily group by group
                if self.lazy:
                    need = ~sampled.view(-1).take(base_g + g)
                    if bool(need.any()):
                        row = alpha.view(E * G, K).index_select(0, base_g + g)
                        draw = torch._standard_gamma(row.clamp_min(1e-30), generator=gen) * (row > 0)
                        draw = draw / draw.sum(-1, keepdim=True)
                        cur = theta.view(E * G, K).index_select(0, base_g + g)
                        theta.view(E * G, K).index_copy_(0, base_g + g, torch.where(need.unsqueeze(-1), draw, cur))
                        sampled.view(-1).index_fill_(0, base_g + g, True)
                p_out = theta.view(E * G, K).index_select(0, base_g + g) * valid_v.index_select(0, sa)
                cdf = p_out.cumsum(-1)
                u = unif[t] * cdf[:, -1:]
                k = (u > cdf).sum(-1).clamp_max(K - 1)
                sak = sa * K + k
                s2 = succ_v.take(sak)
                rew[:, t] = torch.where(alive, rewards_v.take(sak), zero)
                path_node[:, t] = torch.where(alive & in_tree, node, minus_one)
                path_act[:, t] = a
                # the first step that leaves the tree adds its child (one node per distinct edge)
                edge = (flat_node * A + a) * S + s2
                child = children_v.take(edge)
                expand = alive & in_tree & (child < 0)
                if bool(expand.any()):
                    uniq, inverse = torch.unique(edge[expand], return_inverse=True)
                    run_u = uniq // (M * A * S)
                    per_run = torch.bincount(run_u, minlength=B)
                    first = torch.cumsum(per_run, 0) - per_run
                    new_u = n_nodes[run_u] + torch.arange(uniq.numel()) - first[run_u]
                    children_v.index_copy_(0, uniq, new_u)
                    visits_v.index_add_(0, run_u * M + new_u, torch.ones_like(new_u, dtype=visits.dtype))
                    n_nodes = n_nodes + per_run
                node = torch.where(in_tree & ~expand, child, minus_one)
                alive = alive & ~terminal.take(s2)
                s = s2
            # back up the discounted returns along the tree paths
            ret = torch.zeros(E, dtype=torch.float64)
            returns = torch.empty(E, D, dtype=torch.float64)
            for t in range(D - 1, -1, -1):
                ret = rew[:, t] + gamma * ret
                returns[:, t] = ret
            on = path_node >= 0
            bi = runs.unsqueeze(-1).expand(E, D)[on]
            ni, ai = path_node[on], path_act[on]
            visits.index_put_((bi, ni), torch.ones_like(ni, dtype=visits.dtype), accumulate=True)
            n_sa.index_put_((bi, ni, ai), torch.ones_like(ni, dtype=n_sa.dtype), accumulate=True)
            q_sum.index_put_((bi, ni, ai), returns[on].to(q_sum.dtype), accumulate=True)
        self.simulations_run += rounds * E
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
        tensordict.set(self.action_key, b.encode_action(action, batch, tensordict.device))
        return tensordict
