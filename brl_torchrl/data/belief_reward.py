"""The belief reward ``R⁺`` of a Bayes-adaptive MDP, as a replay-buffer transform (BOReL).

A transition ``(s_t, a_t, s_{t+1})`` of a trial pays a reward that depends on the unknown task ``m``. The
Bayes-adaptive MDP's reward is its expectation under the belief held before the step,

    ``R⁺_t = E_{m ~ b_t}[ R(s_t, a_t, s_{t+1}; m) ]``,

and a Q-function trained on ``R⁺`` has the same fixed point as one trained on the sampled rewards (their
difference has mean zero given the history) but lower-variance targets: two trials with the same history
and different tasks get the same ``R⁺``. Dorfman, Shenfeld & Tamar (2021, BOReL) train the policy of
online off-policy variBAD on ``R⁺``.

:class:`BeliefReward` writes ``("next", out_key)`` for stored trials ``[*B, T]`` from one of three beliefs:

- :class:`~brl_torchrl.beliefs.GoalPosterior`, the exact posterior of a goal-search domain (recomputed
  along each trial): ``R⁺ = b_t(c′) r_goal + (1 − b_t(c′)) r_step`` with ``c′`` the cell reached;
- :class:`~brl_torchrl.modules.MultiHeadBernoulliRewardDecoder`, the VAE's: the same with ``b_t(c′)``
  replaced by ``E_{m ~ N(μ_t, σ_t²)}[σ(f(m)[c′])]`` over ``num_samples`` draws (``normalise=True``: each
  draw's heads as one goal distribution, ``σ(f(m)[c′]) / Σ_c σ(f(m)[c])``, for domains with exactly one goal
  cell; independent heads need not sum to one, and their excess mass on the cells already searched makes
  searching look cheaper than it is);
- :class:`~brl_torchrl.modules.RewardRegressionDecoder`, the VAE's for continuous rewards:
  ``R⁺ = E_{m ~ N(μ_t, σ_t²)}[ r̂(m, s_t, a_t, s_{t+1}) ]``.

The decoders read the posterior before the step, ``(belief_mean, belief_logvar)`` at the root, as
:class:`~brl_torchrl.data.StateRelabel` (or :class:`~brl_torchrl.beliefs.VAEBelief`) writes them.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from brl_envs.domains import varibad_gridworld
    >>> from brl_torchrl.beliefs import GoalPosterior
    >>> from brl_torchrl.data import BeliefReward
    >>> prior = varibad_gridworld()
    >>> cells = torch.tensor([[2, 3, 2]])  # cells reached: two candidate goals, then back to the first
    >>> xy = prior.coords[cells].float()
    >>> td = TensorDict({"observation": xy, "next": {"observation": xy, "reward": torch.full((1, 3, 1), -0.1),
    ...                  "done": torch.tensor([[[False], [False], [True]]])}}, batch_size=[1, 3])
    >>> BeliefReward(GoalPosterior(prior))(td)["next", "belief_reward"].squeeze(-1)  # -1/21, -0.9/20, -0.1
    tensor([[-0.0476, -0.0450, -0.1000]])
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from brl_torchrl.beliefs.goal_posterior import GoalPosterior
from brl_torchrl.modules.varibad import MultiHeadBernoulliRewardDecoder, RewardRegressionDecoder, _pairwise_inputs

__all__ = ["BeliefReward", "BELIEF_SOURCES"]

#: what :class:`BeliefReward` takes as its belief
BELIEF_SOURCES = (GoalPosterior, MultiHeadBernoulliRewardDecoder, RewardRegressionDecoder)


class BeliefReward(Transform):
    """``("next", out_key) = R⁺_t``, the reward expected under the belief before each step (module docstring).

    Args:
        belief: a :class:`~brl_torchrl.beliefs.GoalPosterior` (exact), a
            :class:`~brl_torchrl.modules.MultiHeadBernoulliRewardDecoder` or a
            :class:`~brl_torchrl.modules.RewardRegressionDecoder` (the VAE's decoder).
        goal_reward, step_reward: the two rewards of a goal-search domain (default: the
            ``GoalPosterior``'s prior's); required with the Bernoulli decoder, unused by the regression one.
        num_samples: latent draws per transition for the decoders' expectation (the reference: 40).
        normalise: Bernoulli decoder only: normalise each draw's heads over the cells (one goal cell).
        generator: the ``torch.Generator`` of those draws (default: torch's global one).
        next_observation_key: the ``"next"`` state reached (default ``final_observation`` when the data
            have it: the state before an in-step inner-episode reset; else ``observation``).
        mean_key, logvar_key: the root's posterior before the step (decoders only).
        out_key: written under ``"next"``.

    Paper: Dorfman, Shenfeld & Tamar (2021), Offline Meta Reinforcement Learning -- Identifiability
    Challenges and Effective Data Collection Strategies (BOReL).
    """

    def __init__(self, belief, *, goal_reward: float | None = None, step_reward: float | None = None,
                 num_samples: int = 40, normalise: bool = False, generator: torch.Generator | None = None,
                 observation_key="observation", action_key="action", next_observation_key=None,
                 mean_key="belief_mean", logvar_key="belief_logvar", out_key="belief_reward"):
        if not isinstance(belief, BELIEF_SOURCES):
            allowed = ", ".join(c.__name__ for c in BELIEF_SOURCES)
            raise TypeError(f"BeliefReward: belief must be one of {allowed}; got {type(belief).__name__}")
        if isinstance(belief, GoalPosterior):
            goal_reward = belief.goal_reward if goal_reward is None else goal_reward
            step_reward = belief.step_reward if step_reward is None else step_reward
        elif isinstance(belief, MultiHeadBernoulliRewardDecoder) and (goal_reward is None or step_reward is None):
            raise ValueError("BeliefReward: a MultiHeadBernoulliRewardDecoder predicts whether the goal is "
                             "reached; give goal_reward and step_reward (the domain's two rewards)")
        if normalise and not isinstance(belief, MultiHeadBernoulliRewardDecoder):
            raise ValueError(f"BeliefReward: normalise=True applies to a MultiHeadBernoulliRewardDecoder's heads, "
                             f"not to a {type(belief).__name__}")
        if int(num_samples) < 1:
            raise ValueError(f"BeliefReward: num_samples must be >= 1, got {num_samples}")
        super().__init__(in_keys=[], out_keys=[("next", out_key)])
        self.belief = belief
        self.goal_reward = None if goal_reward is None else float(goal_reward)
        self.step_reward = None if step_reward is None else float(step_reward)
        self.num_samples, self.normalise, self.generator = int(num_samples), bool(normalise), generator
        self.observation_key, self.action_key = observation_key, action_key
        self._next_obs_key = next_observation_key
        self.mean_key, self.logvar_key, self.out_key = mean_key, logvar_key, out_key

    def _mix(self, p: torch.Tensor) -> torch.Tensor:
        return p * self.goal_reward + (1.0 - p) * self.step_reward

    def _latents(self, td: TensorDictBase) -> torch.Tensor:
        """``[N, K, L]`` draws of ``N(μ_t, σ_t²)`` for the ``N`` transitions of ``td`` (flattened)."""
        for key in (self.mean_key, self.logvar_key):
            if key not in td.keys():
                raise KeyError(f"BeliefReward: the data have no {key!r} (the posterior before each step; "
                               f"StateRelabel or VAEBelief writes it)")
        mean = td.get(self.mean_key)
        mean = mean.reshape(-1, 1, mean.shape[-1])
        std = td.get(self.logvar_key).reshape(mean.shape).mul(0.5).exp()
        where = mean.device if self.generator is None else self.generator.device
        noise = torch.randn((mean.shape[0], self.num_samples, mean.shape[-1]), generator=self.generator,
                            dtype=mean.dtype, device=where)
        return mean + std * noise.to(mean.device)

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td = tensordict
        if td.batch_dims < 1:
            raise ValueError("BeliefReward: expects trials [*B, T] (time last)")
        nxt = td.get("next")
        nk = self._next_obs_key or ("final_observation" if "final_observation" in nxt.keys() else
                                    self.observation_key)
        reached = nxt.get(nk)
        if isinstance(self.belief, GoalPosterior):
            post = self.belief.forward(td.clone(False)).get(self.belief.posterior_key)  # b_t, before the step
            cell = self.belief.data_cells(reached, td.batch_dims)
            out = self._mix(post.gather(-1, cell.unsqueeze(-1).to(post.device)))
        else:
            dec = self.belief
            dev = next(dec.parameters()).device
            z = self._latents(td).to(dev)  # [N, K, L]
            n = z.shape[0]
            s2 = self._per_transition(reached, td.batch_dims, n).to(dev)
            if isinstance(dec, MultiHeadBernoulliRewardDecoder):
                cells = dec.cells(s2).reshape(n, 1, 1).expand(n, z.shape[1], 1)
                probs = dec.probabilities(z)  # [N, K, S]
                if self.normalise:
                    probs = probs / probs.sum(-1, keepdim=True)
                out = self._mix(probs.gather(-1, cells).mean(1))
            else:
                obs = self._per_transition(td.get(self.observation_key), td.batch_dims, n).to(dev)
                act = self._per_transition(td.get(self.action_key), td.batch_dims, n).to(dev)
                out = dec.net(_pairwise_inputs(z, dec._parts(obs, act, s2))).mean(1)  # [N, 1, 1]
        dtype = nxt.get("reward").dtype if "reward" in nxt.keys() else torch.float32
        nxt.set(self.out_key, out.reshape(*td.batch_size, 1).to(device=td.device, dtype=dtype))
        return td

    @staticmethod
    def _per_transition(value: torch.Tensor, batch_ndim: int, n: int) -> torch.Tensor:
        """``[N, 1, d]`` (or ``[N, 1]`` for a value without a feature dimension, e.g. an action index)."""
        return value.reshape(n, 1, -1) if value.ndim > batch_ndim else value.reshape(n, 1)

    def _call(self, tensordict):  # pragma: no cover - forward is the entry point
        return self.forward(tensordict)
