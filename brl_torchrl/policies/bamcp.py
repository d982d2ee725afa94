"""BAMCP: Bayes-adaptive Monte-Carlo planning (Guez, Silver & Dayan 2012), batched over runs.

Each real step grows a UCT search tree over histories from the current hyper-state ``(s, α)``.
Every simulation draws ONE MDP ``θ ~ Dir(α)`` from the posterior at the root (*root sampling*) --
lazily, one parameter group the first time the simulation needs it, which is the same distribution
-- and follows it to the depth bound ``d``, the smallest with ``γ^d < ε_d`` (one bound for tree and
rollout together: ``⌈log ε_d / log γ⌉ = 90`` for ``γ = 0.95``, ``ε_d = 0.01``). In the tree the
action maximises

    Q(h, a) + c √(log(N(h) + 1) / N(h, a)),      untried actions (N(h, a) = 0) first,

with ``N(h)`` the simulations through ``h``, ``N(h, a)`` those that took ``a`` there, ``Q(h, a)``
their mean discounted return, and ties broken at random. A simulation that reaches ``s'`` through
an ``(h, a)`` taken before adds the node ``h a s'`` and goes on in the tree from it; the first visit
of an ``(h, a)`` hands over to the rollout policy: ε-greedy (``ε = 0.5``) on a Q-function learnt by
Q-learning (step 0.2, initialised to 0) on the REAL transitions only, ``Q(s, a) += η (r + γ max_b
Q(s', b) - Q(s, a))``. So one node is added per simulation. Returns are backed up along the tree
path. The action taken is the root action of best mean return (ties at random). These are the
choices of Guez et al.'s code (``c = 3``, ``ε = 0.5``, ``η = 0.2``, ``ε_d = 0.01``).

Rewards are known: ``r(s, a, s')`` on the belief's successors, or ``R(s, a)`` (``[S, A]``) as in the
paper. With an untied (full) belief the successors the true model lacks need a reward too: a table
that is 0 there tells the planner that ``(s, a)`` pays only if it reaches its true successor, which the
posterior does not yet know (on Double-loop that hid the loops' rewards and cost a third of the score).
:func:`~brl_torchrl.policies.known_rewards` pays ``R(s, a)`` on every successor where the domain's
rewards do not depend on ``s'``, and refuses the table where they do.

The search of all ``B`` runs of a batched env advances in lockstep in torch: one tensor op serves
every run (and ``parallel_simulations`` simulations per run), so the cost of a simulation step is
shared by the batch. Trees are not reused between real steps (each step starts a fresh tree from
the new root); reusing the subtree of the real transition would save simulations but is not done.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDictBase

from brl_torchrl.beliefs.dirichlet import DirichletBelief
from brl_torchrl.planning.solvers import _keep_torch_threads, numba_available
from brl_torchrl.posteriors import SparseDirichletPrior, sample_dirichlet
from brl_torchrl.posteriors.sparse import check_support_prior

from ._base import BeliefReader, StatefulPolicy, positive_int, random_argmax

__all__ = ["BAMCPPolicy", "depth_bound"]


def depth_bound(discount: float, epsilon: float) -> int:
    """Smallest ``d`` with ``γ^d < ε``: deeper rewards change values by less than ``ε·r_max/(1-γ)``."""
    if not 0 < discount < 1:
        raise ValueError(f"a depth bound from γ needs 0 < γ < 1, got {discount}; give max_depth instead")
    if not 0 < epsilon < 1:
        raise ValueError(f"depth_epsilon must lie in (0, 1), got {epsilon}")
    return max(1, math.ceil(math.log(epsilon) / math.log(discount)))


def uct_score(mean: torch.Tensor, n_sa: torch.Tensor, n: torch.Tensor, c: float) -> torch.Tensor:
    """UCT's score ``Q(h, a) + c √(log(N(h) + 1) / N(h, a))`` (Guez et al.'s code), ``+∞`` for an
    untried action (``N(h, a) = 0``): untried actions come first, in random order."""
    bonus = c * torch.sqrt(torch.log(n + 1) / n_sa.clamp_min(1))
    return torch.where(n_sa == 0, torch.full((), math.inf, dtype=mean.dtype), mean + bonus)


def _argmax_with_noise(q: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """argmax with ties (within 1e-9 relative, or equal infinities) broken by ``noise``."""
    best = q.max(-1, keepdim=True).values
    floor = torch.where(torch.isinf(best), best, best - 1e-9 * (1 + best.abs()))
    return torch.where(q >= floor, noise + 1, noise).argmax(-1)


class BAMCPPolicy(StatefulPolicy):
    """BAMCP over a :class:`DirichletBelief` (tabular transitions, known rewards).

    Args:
        belief: the env's belief transform (structure, pseudo-counts, statistics).
        rewards: known mean rewards ``[S, A, K]`` on ``belief.successors``, or ``[S, A]`` (``R(s, a)``,
            the same for every successor, as in Guez et al.: see the module's notes).
        discount: γ of the planning problem.
        num_simulations: simulations per real step (the budget).
        exploration: UCT constant ``c`` (3 in Guez et al.; of the scale of the returns).
        max_depth: simulation depth; default :func:`depth_bound` ``(γ, depth_epsilon)``.
        rollout_epsilon: ε of the ε-greedy rollout policy.
        rollout_lr: step size ``η`` of the rollout policy's Q-learning on real transitions (0.2, as
            in Guez et al.'s code).
        lazy_sampling: sample a group's parameters only when a simulation first needs them
            (``False``: the whole model at the start of each simulation; same distribution).
        parallel_simulations: ``P`` simulations per run advance together on the run's tree, which
            is updated after each group of ``P`` (batch MCTS: ``P = 1`` is sequential BAMCP; larger
            ``P`` trades statistics that are up to ``P - 1`` simulations stale for throughput).
        backend: ``"numba"`` (a compiled sequential search per run, runs in parallel over cores; the
            default when numba is installed), ``"torch"`` (lockstep tensor search over runs), or
            ``"auto"``.
        support_prior: a :class:`~brl_torchrl.posteriors.SparseDirichletPrior` to plan with
            instead of the belief's Dirichlet: each simulation draws every row it needs from the
            sparse Dirichlet-multinomial posterior of the belief's counts (the outcomes the belief
            allows are the possible ones; its pseudo-counts are not used). Numba backend only.
        seed: seed of the policy's generator.

    State in the tensordict (per sub-env, fresh at trial start): the rollout policy's Q-function
    ``bamcp_rollout_q [S, A]`` and the previous ``(s, a)`` ``bamcp_prev [2]``. Simulations stop in
    the posterior's terminal states.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import chain
        >>> from torchrl.modules.utils import get_env_transforms_from_module
        >>> from brl_torchrl.policies import known_rewards
        >>> prior = chain(prior="tied")
        >>> belief = DirichletBelief.from_prior(prior)
        >>> env = TransformedEnv(TabularBAMDPEnv(prior, 4, seed=0), belief)
        >>> policy = BAMCPPolicy(belief, rewards=known_rewards(prior, belief), num_simulations=50, seed=0)
        >>> env = env.append_transform(get_env_transforms_from_module(policy))
        >>> env.rollout(3, policy)["action"].shape
        torch.Size([4, 3])
    """

    def __init__(self, belief: DirichletBelief, *, rewards: torch.Tensor, discount: float = 0.95,
                 num_simulations: int = 1000, exploration: float = 3.0, max_depth: int | None = None,
                 depth_epsilon: float = 0.01, rollout_epsilon: float = 0.5, rollout_lr: float = 0.2,
                 lazy_sampling: bool = True, parallel_simulations: int = 1, backend: str = "auto",
                 support_prior: SparseDirichletPrior | None = None, seed: int | None = None,
                 action_key="action"):
        super().__init__()
        self.reader = BeliefReader(belief, "BAMCPPolicy")
        self.posterior = self.reader.posterior
        if rewards is None:
            raise ValueError("BAMCP plans with known rewards: pass rewards=known_rewards(prior, belief)")
        rewards = self.posterior.reward_table(rewards)
        self.num_simulations = positive_int("num_simulations", num_simulations)
        if max_depth is None:
            max_depth = depth_bound(discount, depth_epsilon)
        self.max_depth = positive_int("max_depth", max_depth)
        if not 0 < discount <= 1:
            raise ValueError(f"discount must lie in (0, 1], got {discount}")
        if not 0 <= exploration < math.inf:
            raise ValueError(f"exploration must be a finite number >= 0, got {exploration}")
        if not 0 < rollout_lr <= 1:
            raise ValueError(f"rollout_lr (the rollout Q-table's learning rate) must lie in (0, 1], got "
                             f"{rollout_lr}")
        if not isinstance(lazy_sampling, bool):
            raise ValueError(f"lazy_sampling must be True or False, got {lazy_sampling!r}")
        if not 0 <= rollout_epsilon <= 1:
            raise ValueError(f"rollout_epsilon must lie in [0, 1], got {rollout_epsilon}")
        self.discount, self.c = float(discount), float(exploration)
        self.rollout_epsilon, self.rollout_lr = float(rollout_epsilon), float(rollout_lr)
        self.lazy = bool(lazy_sampling)
        self.parallel = positive_int("parallel_simulations", parallel_simulations)
        if backend not in ("auto", "numba", "torch"):
            raise ValueError(f"backend must be 'auto', 'numba' or 'torch', got {backend!r}")
        if backend == "auto":
            backend = "numba" if numba_available() else "torch"
        if backend == "numba" and not numba_available():
            raise ValueError("backend='numba' needs the numba package")
        if backend == "numba" and (not self.lazy or self.parallel != 1):
            raise ValueError("the numba backend runs sequential simulations with lazy sampling: "
                             "use backend='torch' for lazy_sampling=False or parallel_simulations > 1")
        support_prior = check_support_prior(support_prior)
        if support_prior is not None and backend != "numba":
            raise ValueError("support_prior (the sparse Dirichlet-multinomial) is planned with by the numba "
                             "backend only: install numba or leave support_prior=None")
        self.backend, self.support_prior = backend, support_prior
        self.register_buffer("_rewards", rewards)
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(seed)
        self.action_key = action_key
        self.next_observation_key = "final_observation"
        self.in_keys = [self.reader.observation_key, self.reader.counts_key, self.next_observation_key,
                        *self.state_spec(), self.init_key]
        self.out_keys = [action_key] + [("next", k) for k in self.state_spec()]
        self.simulations_run = 0

    def state_spec(self) -> dict:
        S, A = self.posterior.num_states, self.posterior.num_actions
        return {"bamcp_rollout_q": ((S, A), torch.float64), "bamcp_prev": ((2,), torch.long)}

    # ------------------------------------------------------------------ rollout policy
    def learn_rollout(self, q_rollout, prev, init, s_now, s_reached):
        """One Q-learning step of the rollout policy on the real transition ``(s, a) → s_reached``
        of every sub-env not at a trial start; returns the new ``Q [B, S, A]``."""
        q_rollout = torch.where(init.view(-1, 1, 1), torch.zeros((), dtype=q_rollout.dtype), q_rollout)
        learn = ~init
        if not bool(learn.any()):
            return q_rollout
        runs = learn.nonzero().squeeze(-1)
        s, a = prev[runs, 0], prev[runs, 1]
        k = self.posterior.outcome_index[s, a, s_reached[runs]].clamp_min(0)
        r = self._rewards[s, a, k]
        target = r + self.discount * q_rollout[runs, s_now[runs]].max(-1).values
        q = q_rollout[runs, s, a]
        q_rollout = q_rollout.clone()
        q_rollout[runs, s, a] = q + self.rollout_lr * (target - q)
        return q_rollout

    # ------------------------------------------------------------------ search
    @torch.no_grad()
    def search(self, root: torch.Tensor, counts: torch.Tensor,
               q_rollout: torch.Tensor | None = None) -> torch.Tensor:
        """Root action values ``[B, A]`` (mean simulated returns) after the simulation budget, with
        the rollout policy's ``q_rollout [B, S, A]`` (default: zeros)."""
        if q_rollout is None:
            S, A = self.posterior.num_states, self.posterior.num_actions
            q_rollout = torch.zeros(root.shape[0], S, A, dtype=torch.float64)
        q_rollout = q_rollout.to(torch.float64).contiguous()
        if self.backend == "numba":
            return self._search_numba(root, counts, q_rollout)
        return self._search_torch(root, counts, q_rollout)

    def _search_numba(self, root, counts, q_rollout):
        from ._bamcp_numba import bamcp_search  # numba is imported only by this backend

        b = self.posterior
        B = root.shape[0]
        counts = counts.to(torch.float64)
        possible = b.possible.contiguous()
        if self.support_prior is None:
            alpha = b.posterior_alpha(counts).numpy()
            sparse_pk = np.zeros((B, 0, 0))
        else:  # the kernel draws rows from the support-size posterior and the counts
            alpha = counts.contiguous().numpy()
            sparse_pk = self.support_prior.support_posterior(counts, possible).contiguous().numpy()
        seeds = torch.randint(0, 2**62, (B,), generator=self.generator).numpy()
        # numba's OpenMP layer resets the thread count torch shares: restored after the search
        q = _keep_torch_threads(
            bamcp_search,
            root.numpy().astype("int64"), alpha, b.group.numpy(), b.successors.numpy(),
            b.valid.numpy(), self._rewards.numpy(), b.terminal.numpy(),
            q_rollout.numpy(), self.num_simulations, self.max_depth, self.discount, self.c,
            self.rollout_epsilon, seeds, sparse_pk, possible.numpy(),
            self.support_prior.alpha if self.support_prior is not None else 0.0,
        )
        self.simulations_run += self.num_simulations * B
        return torch.from_numpy(q)

    def _search_torch(self, root: torch.Tensor, counts: torch.Tensor, q_rollout: torch.Tensor) -> torch.Tensor:
        b = self.posterior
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
        group, succ, valid = b.group, b.successors, b.valid
        terminal = b.terminal
        children = torch.full((B, M, A, S), -1, dtype=torch.long)
        visits = torch.zeros(B, M)
        n_sa = torch.zeros(B, M, A)
        q_sum = torch.zeros(B, M, A)
        n_nodes = torch.ones(B, dtype=torch.long)
        q_ro = q_rollout[runs]
        zero = torch.zeros((), dtype=torch.float64)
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
                theta = sample_dirichlet(alpha, gen).contiguous()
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
                n_tot = visits_v.take(flat_node).unsqueeze(-1)
                mean = q_sum_v.index_select(0, flat_node) / na.clamp_min(1)
                a_tree = _argmax_with_noise(uct_score(mean, na, n_tot, self.c), tie[t, 0])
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
                        draw = sample_dirichlet(row, gen)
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
                # a missing child h a s' is added when (h, a) was taken before (one node per
                # simulation, per distinct edge): the simulation goes on in the tree from it;
                # a first visit of (h, a) leaves the tree for the rollout policy
                edge = (flat_node * A + a) * S + s2
                child = children_v.take(edge)
                tried = na.gather(-1, a.unsqueeze(-1)).squeeze(-1) > 0
                expand = alive & in_tree & (child < 0) & tried & ~terminal.take(s2)
                if bool(expand.any()):
                    uniq, inverse = torch.unique(edge[expand], return_inverse=True)
                    run_u = uniq // (M * A * S)
                    per_run = torch.bincount(run_u, minlength=B)
                    first = torch.cumsum(per_run, 0) - per_run
                    new_u = n_nodes[run_u] + torch.arange(uniq.numel()) - first[run_u]
                    children_v.index_copy_(0, uniq, new_u)
                    n_nodes = n_nodes + per_run
                    child = child.masked_scatter(expand, new_u[inverse])
                node = torch.where(in_tree & (child >= 0), child, minus_one)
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
        r = self.reader
        s = r.states(tensordict).cpu()
        n = s.numel()
        counts = r.counts(tensordict, n).cpu()
        state, init = self.read_state(tensordict, n)
        # the state reached by the previous action (before an in-step reset, when the env has one)
        reached = tensordict.get(self.next_observation_key, None)
        s_reached = s if reached is None else r.state_index(reached).cpu()
        q_ro = self.learn_rollout(state["bamcp_rollout_q"].cpu(), state["bamcp_prev"].cpu(), init.cpu(), s,
                                  s_reached)
        q = self.search(s, counts, q_ro)
        action = random_argmax(q, self.generator)
        r.write_action(tensordict, action, self.action_key)
        self.write_state(tensordict, {"bamcp_rollout_q": q_ro.to(tensordict.device),
                                      "bamcp_prev": torch.stack([s, action], -1).to(tensordict.device)})
        return tensordict
