"""The variBAD ELBO over whole trials (Zintgraf et al., ICLR 2020)."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch.distributions import Normal, kl_divergence
from torchrl.objectives import LossModule

from ..modules.varibad import (
    MultiHeadBernoulliRewardDecoder,
    RewardRegressionDecoder,
    StateTransitionDecoder,
    TaskDecoder,
    TrajectoryEncoder,
)

__all__ = ["VariBADLoss", "gaussian_kl", "KL_TARGETS", "KL_TRIAL_REDUCTIONS"]

KL_TARGETS = ("previous", "prior")
KL_TRIAL_REDUCTIONS = ("mean", "sum")


def gaussian_kl(mean_q, logvar_q, mean_p, logvar_p) -> torch.Tensor:
    """``KL(N(μ_q, σ_q²) || N(μ_p, σ_p²))`` of diagonal Gaussians, summed over the last dim.

    :func:`torch.distributions.kl_divergence` of two :class:`~torch.distributions.Normal` (scales
    ``exp(logvar / 2)``, arguments not validated), i.e. the closed form
    ``½ Σ [log σ_p² − log σ_q² + (σ_q² + (μ_q − μ_p)²) / σ_p² − 1]``.

    Examples:
        >>> z = torch.zeros(3)
        >>> float(gaussian_kl(z + 1, z, z, z))
        1.5
    """
    q = Normal(mean_q, (0.5 * logvar_q).exp(), validate_args=False)
    p = Normal(mean_p, (0.5 * logvar_p).exp(), validate_args=False)
    return kl_divergence(q, p).sum(-1)


class VariBADLoss(LossModule):
    """Negative ELBO of variBAD on a batch of whole trials ``[B, T]``.

    For every posterior ``q_t = q(m | τ:t)``, ``t = 0 … T`` (``t = 0`` is the prior from ``h_0``):

    ``L = Σ_t [ Σ_j −log p(r_{j+1} | s_j, a_j, s_{j+1}, m_t) (+ states, + task) ] + β Σ_t KL(q_t || q_{t−1})``

    with ``m_t ~ q_t`` reparameterised, ``q_{−1} = N(0, I)`` (``kl_to="previous"``, the paper's choice) or
    ``KL(q_t || N(0, I))`` for every ``t`` (``kl_to="prior"``). Terms are summed over decodes ``j`` and
    ELBO terms ``t`` (``average_terms=True`` averages instead) and averaged over trials; ``kl_trials="sum"``
    sums the KL over the batch's trials instead (the variBAD reference's reduction: with its decodes
    averaged over trials, its KL weighs ``B`` times more than with ``"mean"``, for ``B`` trials per batch).
    ``elbo_subsample`` / ``decode_subsample`` draw that many ``t`` / ``j`` per trial for long trials;
    the sums over the drawn terms are rescaled to estimate the full ones (``rescale_subsamples=True``),
    or left as drawn, with the KL summed over the drawn ``t`` only (``False``: the variBAD reference's
    subsampling, which weighs the KL ``T / decode_subsample`` times more against the decodes);
    ``decode_only_past`` keeps ``j < t``; ``tbptt`` truncates the encoder's backpropagation through time
    to that many steps (the reference's cheetah-vel uses 50).

    **Trials of different lengths** (a fall ends an episode early, so a trial can be short) come padded to
    ``[B, T]`` with a boolean mask ``[B, T]`` under the ``mask`` key (``("collector", "mask")``, as TorchRL's
    ``split_trajectories`` writes it), true on each trial's first ``n_b`` steps. A trial then has the
    ``n_b + 1`` posteriors ``q_0 … q_{n_b}`` and the ``n_b`` decodes of its own steps, and the loss is the
    mean of each trial's loss alone: padded steps are never read. Subsamples are drawn within each trial, with
    replacement where it has fewer terms than the subsample (as the reference), and rescaled to its own
    ``n_b + 1`` / ``n_b``. Without the key every trial has all ``T`` steps.

    Output keys: ``loss_reward``, ``loss_state``, ``loss_task`` (each only with its decoder),
    ``loss_kl`` (already multiplied by ``kl_weight``), and ``kl`` (unweighted, not trained on).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from brl_torchrl.modules import TrajectoryEncoder, MultiHeadBernoulliRewardDecoder, grid_cell_index
        >>> enc = TrajectoryEncoder(obs_dim=2, action_dim=5)
        >>> loss = VariBADLoss(enc, reward_decoder=MultiHeadBernoulliRewardDecoder(
        ...     5, 25, cell_index=grid_cell_index(5)))
        >>> B, T = 4, 6
        >>> td = TensorDict({"observation": torch.zeros(B, T, 2), "action": torch.zeros(B, T, dtype=torch.long),
        ...                  ("next", "reward"): -0.1 * torch.ones(B, T, 1),
        ...                  ("next", "final_observation"): torch.zeros(B, T, 2)}, [B, T])
        >>> sorted(loss(td).keys())
        ['kl', 'loss_kl', 'loss_reward']
        >>> # trials of 6, 4, 6 and 2 steps, padded to T = 6
        >>> td["collector", "mask"] = torch.arange(T) < torch.tensor([[6], [4], [6], [2]])
        >>> bool(loss(td)["loss_reward"] > 0)
        True
    """

    @dataclass
    class _AcceptedKeys:
        observation: NestedKey = "observation"
        next_observation: NestedKey = ("next", "final_observation")
        action: NestedKey = "action"
        reward: NestedKey = ("next", "reward")
        task: NestedKey = "task"
        mask: NestedKey = ("collector", "mask")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        encoder: TrajectoryEncoder,
        *,
        reward_decoder: MultiHeadBernoulliRewardDecoder | RewardRegressionDecoder | None = None,
        state_decoder: StateTransitionDecoder | None = None,
        task_decoder: TaskDecoder | None = None,
        kl_weight: float = 0.01,
        kl_to: str = "previous",
        reward_coeff: float = 1.0,
        state_coeff: float = 1.0,
        task_coeff: float = 1.0,
        average_terms: bool = False,
        elbo_subsample: int | None = None,
        decode_subsample: int | None = None,
        decode_only_past: bool = False,
        tbptt: int | None = None,
        rescale_subsamples: bool = True,
        kl_trials: str = "mean",
    ):
        super().__init__()
        if reward_decoder is None and state_decoder is None and task_decoder is None:
            raise ValueError("VariBADLoss needs at least one decoder "
                             "(reward_decoder, state_decoder or task_decoder)")
        if kl_to not in KL_TARGETS:
            raise ValueError(f"VariBADLoss: kl_to must be one of {KL_TARGETS}, got {kl_to!r}")
        if not kl_weight >= 0:
            raise ValueError(f"VariBADLoss: kl_weight must be >= 0, got {kl_weight!r}")
        for name, v in (("elbo_subsample", elbo_subsample), ("decode_subsample", decode_subsample),
                        ("tbptt", tbptt)):
            if v is not None and (not isinstance(v, int) or v < 1):
                raise ValueError(f"VariBADLoss: {name} must be None or an integer >= 1, got {v!r}")
        self.encoder = encoder
        self.reward_decoder = reward_decoder
        self.state_decoder = state_decoder
        self.task_decoder = task_decoder
        self.kl_weight, self.kl_to = float(kl_weight), kl_to
        self.reward_coeff, self.state_coeff, self.task_coeff = reward_coeff, state_coeff, task_coeff
        self.average_terms = average_terms
        self.elbo_subsample, self.decode_subsample = elbo_subsample, decode_subsample
        self.decode_only_past = decode_only_past
        self.tbptt = tbptt
        if not isinstance(rescale_subsamples, bool):
            raise ValueError(f"VariBADLoss: rescale_subsamples must be a bool, got {rescale_subsamples!r}")
        self.rescale_subsamples = rescale_subsamples
        if kl_trials not in KL_TRIAL_REDUCTIONS:
            raise ValueError(f"VariBADLoss: kl_trials must be one of {KL_TRIAL_REDUCTIONS}, got {kl_trials!r}")
        self.kl_trials = kl_trials
        self._set_in_keys()

    def _set_in_keys(self):
        k = self.tensor_keys
        keys = [k.observation, k.next_observation, k.action, k.reward]
        if self.task_decoder is not None:
            keys.append(k.task)
        self.in_keys = keys

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self._set_in_keys()

    @staticmethod
    def _subsample(n_total: int, n: int | None, B: int, device, counts: torch.Tensor | None = None):
        """Indices ``[B, n]`` drawn without replacement among the ``n_total`` positions, or ``None`` (all of
        them) when ``n`` does not subsample. With ``counts`` ``[B]``: among each trial's first ``counts[b]``
        positions, with replacement where the trial has fewer than ``n`` (the variBAD reference's draw)."""
        if n is None or n >= n_total:
            return None
        keys = torch.rand(B, n_total, device=device)
        if counts is not None:
            keys = keys.masked_fill(torch.arange(n_total, device=device) >= counts.unsqueeze(-1), 2.0)
        idx = keys.argsort(-1)[:, :n].sort(-1).values
        if counts is not None and bool((counts < n).any()):
            rep = (torch.rand(B, n, device=device) * counts.unsqueeze(-1)).long()
            rep = torch.minimum(rep, counts.unsqueeze(-1) - 1).sort(-1).values
            idx = torch.where((counts < n).unsqueeze(-1), rep, idx)
        return idx

    def _trial_lengths(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        """Each trial's number of steps ``[B]`` from the mask, or ``None`` without one; refuses a mask of
        another shape, one that is not a prefix of its trial, or a trial with no step."""
        key = self.tensor_keys.mask
        if key not in tensordict.keys(include_nested=True, leaves_only=True):
            return None
        mask = tensordict.get(key)
        B, T = tensordict.shape
        if mask.shape[-1:] == (1,) and mask.ndim == 3:
            mask = mask.squeeze(-1)
        if tuple(mask.shape) != (B, T):
            raise ValueError(f"VariBADLoss: the mask {key!r} must have the batch's shape {(B, T)} "
                             f"(true on each trial's steps), got shape {tuple(mask.shape)}")
        mask = mask.bool()
        lengths = mask.sum(-1)
        prefix = torch.arange(T, device=mask.device) < lengths.unsqueeze(-1)
        bad = (prefix != mask).any(-1)
        if bool(bad.any()):
            b = int(bad.nonzero()[0])
            raise ValueError(f"VariBADLoss: the mask {key!r} of trial {b} is not true on its first steps and "
                             f"false after them (mask {mask[b].int().tolist()}); pad each trial at its end")
        if bool((lengths == 0).any()):
            b = int((lengths == 0).nonzero()[0])
            raise ValueError(f"VariBADLoss: the mask {key!r} of trial {b} marks no step; every trial needs "
                             "at least one")
        return lengths

    def _check_batch(self, tensordict: TensorDictBase, keys) -> None:
        """Refuse, with the key named, a batch that lacks a key, is empty, or holds NaN/inf."""
        if tensordict.ndim != 2:
            raise ValueError(f"VariBADLoss expects whole trials of shape [B, T], "
                             f"got batch {tuple(tensordict.shape)}")
        present = set(tensordict.keys(include_nested=True, leaves_only=True))
        for key in keys:
            if key not in present:
                raise KeyError(f"VariBADLoss: the batch has no entry {key!r} (expected keys: "
                               f"{self.in_keys}; set them with loss.set_keys(...))")
        if 0 in tuple(tensordict.shape):
            raise ValueError(f"VariBADLoss: empty batch of shape {tuple(tensordict.shape)}; "
                             "it needs at least one trial with at least one step")
        for key in keys:
            value = tensordict.get(key)
            if value.is_floating_point() and not bool(torch.isfinite(value).all()):
                idx = tuple(torch.nonzero(~torch.isfinite(value))[0].tolist())
                raise ValueError(f"VariBADLoss: {key!r} is not finite (value {value[idx].item()} "
                                 f"at index {idx}); NaN/inf inputs would give NaN losses")

    def posteriors(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """``(μ, logvar)`` of ``q_0 … q_T`` for trials ``[B, T]``: two ``[B, T+1, L]`` tensors."""
        k = self.tensor_keys
        self._check_batch(tensordict, [k.action, k.reward, k.next_observation])
        hidden = self.encoder(tensordict.get(k.action), tensordict.get(k.reward),
                              tensordict.get(k.next_observation), tbptt=self.tbptt)
        return self.encoder.posterior(hidden)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.tensor_keys
        self._check_batch(tensordict, self.in_keys)
        B, T = tensordict.shape
        dev = tensordict.device if tensordict.device is not None else self.encoder.fc_mean.weight.device
        mean, logvar = self.posteriors(tensordict)  # [B, T+1, L]

        # KL terms over all T+1 posteriors.
        if self.kl_to == "previous":
            zeros = torch.zeros_like(mean[:, :1])
            mean_p = torch.cat([zeros, mean[:, :-1]], 1)
            logvar_p = torch.cat([zeros, logvar[:, :-1]], 1)
        else:
            mean_p, logvar_p = torch.zeros_like(mean), torch.zeros_like(logvar)
        kl = gaussian_kl(mean, logvar, mean_p, logvar_p)  # [B, T+1]

        # ELBO terms (which posteriors) and decodes (which timesteps); with a mask, within each trial.
        lengths = self._trial_lengths(tensordict)
        t_all = torch.arange(T + 1, device=dev)
        n_e, n_d = (None, None) if lengths is None else (lengths + 1, lengths)
        e_idx = self._subsample(T + 1, self.elbo_subsample, B, dev, n_e)
        d_idx = self._subsample(T, self.decode_subsample, B, dev, n_d)
        kl_valid = None if lengths is None else (t_all < n_e.unsqueeze(-1)).to(mean.dtype)  # [B, T+1]
        E = T + 1 if e_idx is None else e_idx.shape[1]
        D = T if d_idx is None else d_idx.shape[1]
        # which of the E terms / D decodes are a trial's own (None: all), and the rescaling of drawn sums
        e_valid = None if e_idx is not None or lengths is None else kl_valid
        d_valid = None if d_idx is not None or lengths is None else (t_all[:T] < n_d.unsqueeze(-1)).to(mean.dtype)
        if lengths is None:  # one scale for all trials
            e_scale = (T + 1) / E if self.rescale_subsamples else 1.0
            d_scale = T / D if self.rescale_subsamples else 1.0
        else:  # each trial's own: [B, 1] for the decodes' [B, E] sums, [B] for the terms'
            e_scale = n_e.to(mean.dtype) / E if self.rescale_subsamples and e_idx is not None else 1.0
            d_scale = (n_d.to(mean.dtype) / D).unsqueeze(-1) if self.rescale_subsamples and d_idx is not None \
                else 1.0

        def pick(x, idx):
            if idx is None:
                return x
            return x.gather(1, idx.reshape(B, -1, *([1] * (x.ndim - 2))).expand(-1, -1, *x.shape[2:]))

        mean_e, logvar_e = pick(mean, e_idx), pick(logvar, e_idx)
        z = mean_e + (0.5 * logvar_e).exp() * torch.randn_like(mean_e)  # [B, E, L]
        obs, nxt = pick(tensordict.get(k.observation), d_idx), pick(tensordict.get(k.next_observation), d_idx)
        act, rew = pick(tensordict.get(k.action), d_idx), pick(tensordict.get(k.reward), d_idx)

        mask = None
        if self.decode_only_past:
            t_of_e = t_all.expand(B, -1) if e_idx is None else e_idx
            j_of_d = t_all[:T].expand(B, -1) if d_idx is None else d_idx
            mask = (j_of_d.unsqueeze(1) < t_of_e.unsqueeze(2)).to(mean.dtype)  # [B, E, D]
        if d_valid is not None:
            mask = d_valid.unsqueeze(1).expand(B, E, D) if mask is None else mask * d_valid.unsqueeze(1)

        def reduce_decodes(nll):  # [B, E, D] -> [B, E]
            if mask is not None:
                nll = nll * mask
                if self.average_terms:
                    return nll.sum(-1) / mask.sum(-1).clamp_min(1)
                return nll.sum(-1) * d_scale
            return nll.mean(-1) if self.average_terms else nll.sum(-1) * d_scale

        def reduce_terms(per_term):  # [B, E] -> scalar
            if e_valid is not None:
                per_term = per_term * e_valid
                total = per_term.sum(-1) / e_valid.sum(-1) if self.average_terms else per_term.sum(-1)
            else:
                total = per_term.mean(-1) if self.average_terms else per_term.sum(-1) * e_scale
            return total.mean()

        out = {}
        if self.reward_decoder is not None:
            nll = self.reward_decoder.nll(z, obs, act, nxt, rew)
            out["loss_reward"] = self.reward_coeff * reduce_terms(reduce_decodes(nll))
        if self.state_decoder is not None:
            nll = self.state_decoder.nll(z, obs, act, nxt)
            out["loss_state"] = self.state_coeff * reduce_terms(reduce_decodes(nll))
        if self.task_decoder is not None:
            task = tensordict.get(k.task)[:, 0]
            out["loss_task"] = self.task_coeff * reduce_terms(self.task_decoder.nll(z, task))
        if kl_valid is not None:  # a trial's own posteriors q_0 … q_{n_b}
            kl = kl * kl_valid
            kl_total = kl.sum(-1) / kl_valid.sum(-1) if self.average_terms else kl.sum(-1)
        else:
            kl_total = kl.mean(-1) if self.average_terms else kl.sum(-1)
        # as drawn: the KL of the drawn ELBO terms only (the logged "kl" stays the full sum)
        if self.rescale_subsamples or e_idx is None:
            kl_trained = kl_total
        else:
            kl_terms = pick(kl, e_idx)
            kl_trained = kl_terms.mean(-1) if self.average_terms else kl_terms.sum(-1)
        out["loss_kl"] = self.kl_weight * (kl_trained.sum() if self.kl_trials == "sum" else kl_trained.mean())
        out["kl"] = kl_total.mean().detach()
        return TensorDict(out, batch_size=[])
