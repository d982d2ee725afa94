"""Gradient-based meta-RL: MAML's policy-gradient adaptation, E-MAML (Stadie et al. 2018) and ProMP
(Rothfuss et al., ICLR 2019), with :mod:`torch.func`.

A task's pre-update data ``τ ~ π_θ`` (e.g. the first episode of a trial) adapts the policy by ``K``
policy-gradient steps, ``θ' = θ + α ∇_θ J^in(τ, θ)``; the post-update data ``τ' ~ π_θ'`` (the next
episode) scores the adapted policy, and the meta-gradient ``∇_θ J^out(τ', θ'(θ))`` flows back through the
adaptation (second order: ``torch.func.grad`` inside the outer autograd graph). The pieces, usable in any
TorchRL code:

* :func:`make_gaussian_actor` -- a TorchRL ``ProbabilisticActor`` (MLP mean, state-independent
  log-std, ``IndependentNormal`` or ``TanhNormal``), ProMP's policy.
* :func:`actor_log_prob` -- ``log π_θ(a|s)`` of any ``ProbabilisticActor`` under a given parameter dict
  (``torch.func.functional_call``).
* :func:`inner_objective` -- the inner step's surrogate: ``"vpg"`` (MAML / E-MAML) or ``"lvc"``
  (ProMP's low-variance curvature estimator).
* :func:`adapt` -- ``K`` differentiable inner steps (``torch.func.grad``).
* :class:`TaskAdaptedPolicy` -- acts in a batched env with one adapted parameter set per task.
* :func:`task_advantages` -- discounted returns minus a per-task linear feature baseline (ProMP's
  baseline, GAE with ``λ = 1``), normalised per task.
* :class:`ProMPLoss`, :class:`EMAMLLoss` -- TorchRL ``LossModule`` s of the meta-objective.

The data a loss reads: a TensorDict of batch size ``[T]`` (tasks) holding ``"pre"`` and ``"post"``
sub-tensordicts ``[T, n]`` (or ``[T, M, H]``: ``M`` trajectories of ``H`` steps, flattened internally), each
with ``observation`` (the actor's in_keys), ``action``, ``action_log_prob`` (the sampling policy's),
``advantage`` and ``("next", "reward")``.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import InteractionType
from tensordict.utils import NestedKey
from torch import nn
from torch.func import functional_call, grad, vmap
from torchrl.data import Bounded, Categorical, OneHot
from torchrl.envs.utils import ExplorationType, exploration_type, set_exploration_type
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, TanhNormal
from torchrl.objectives import LossModule

from brl_torchrl.modules.direct import DirectTensorDictModule

__all__ = ["INNER_ESTIMATORS", "StateIndependentScale", "make_gaussian_actor", "actor_params", "actor_log_prob",
           "inner_objective", "adapt", "TaskAdaptedPolicy", "linear_feature_baseline", "task_advantages",
           "EMAMLLoss", "ProMPLoss"]

#: inner-step surrogates: ``vpg`` (MAML's ``log π · A``) and ``lvc`` (ProMP's ``π / ⊥π · A``)
INNER_ESTIMATORS = ("vpg", "lvc")


def _positive(owner: str, name: str, value, integer: bool = False):
    ok = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok or not value > 0 or value != value or value == float("inf"):
        what = "an integer >= 1" if integer else "a finite number > 0"
        raise ValueError(f"{owner}: {name} must be {what}, got {value!r}")
    return value


def _nonnegative(owner: str, name: str, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0 or value == float("inf"):
        raise ValueError(f"{owner}: {name} must be a finite number >= 0, got {value!r}")
    return float(value)


# ---------------------------------------------------------------------------------------------- the policy
class StateIndependentScale(nn.Module):
    """``loc ↦ (loc, exp(log_std))`` with a learnt state-independent ``log_std`` (ProMP's ``learn_std``),
    clamped to ``[−5, 2]``.

    Examples:
        >>> loc, scale = StateIndependentScale(2, init_log_std=0.0)(torch.zeros(3, 2))
        >>> scale.shape, float(scale[0, 0].detach())
        (torch.Size([3, 2]), 1.0)
    """

    def __init__(self, action_dim: int, init_log_std: float = 0.0):
        super().__init__()
        self.log_std = nn.Parameter(torch.full((int(action_dim),), float(init_log_std)))

    def forward(self, loc: torch.Tensor):
        return loc, self.log_std.clamp(-5.0, 2.0).exp().expand_as(loc)


def make_gaussian_actor(obs_dim: int, action_spec, *, layers: Sequence[int] = (64, 64),
                        activation: type[nn.Module] = nn.Tanh, init_log_std: float = 0.0,
                        distribution: str = "normal", in_keys: Sequence[NestedKey] = ("observation",),
                        device=None) -> ProbabilisticActor:
    """ProMP's Gaussian MLP policy as a TorchRL ``ProbabilisticActor``:
    ``a ~ N(μ_θ(s), diag(exp(2 log σ)))`` with a state-independent learnt ``log σ`` (``distribution="normal"``,
    ``IndependentNormal``; actions unbounded, clip them for the env), or its tanh-squashed version within
    the spec's bounds (``"tanh_normal"``, TorchRL's ``TanhNormal``). Writes ``loc``, ``scale``, ``action``
    and ``action_log_prob``. It samples by default (``InteractionType.RANDOM``: the adaptation needs
    stochastic actions); ``set_exploration_type(ExplorationType.DETERMINISTIC)`` gives the mean.

    ``action_spec``: a continuous (``Bounded`` / ``Unbounded``) TorchRL spec, or the action size; a discrete
    spec is a ``ValueError`` (the policy is Gaussian).

    Examples:
        >>> from tensordict import TensorDict
        >>> actor = make_gaussian_actor(2, 2, layers=[8])
        >>> out = actor(TensorDict({"observation": torch.zeros(5, 2)}, [5]))
        >>> out["action"].shape, out["action_log_prob"].shape
        (torch.Size([5, 2]), torch.Size([5]))
    """
    if isinstance(action_spec, (Categorical, OneHot)):
        raise ValueError(f"make_gaussian_actor: the action spec is discrete ({type(action_spec).__name__}); "
                         f"a Gaussian policy needs continuous (Bounded / Unbounded) actions")
    if distribution not in ("normal", "tanh_normal"):
        raise ValueError(f"make_gaussian_actor: distribution must be one of normal, tanh_normal, got "
                         f"{distribution!r}")
    action_dim = int(action_spec) if isinstance(action_spec, int) else int(action_spec.shape[-1])
    _positive("make_gaussian_actor", "obs_dim", obs_dim, integer=True)
    _positive("make_gaussian_actor", "action_dim", action_dim, integer=True)
    net = nn.Sequential(MLP(in_features=obs_dim, out_features=action_dim, num_cells=list(layers),
                            activation_class=activation, device=device),
                        StateIndependentScale(action_dim, init_log_std).to(device))
    module = DirectTensorDictModule(net, in_keys=list(in_keys), out_keys=["loc", "scale"])
    spec = None if isinstance(action_spec, int) else action_spec
    if distribution == "normal":
        return ProbabilisticActor(module, in_keys=["loc", "scale"], out_keys=["action"], spec=spec,
                                  distribution_class=IndependentNormal, return_log_prob=True,
                                  default_interaction_type=InteractionType.RANDOM)
    if not isinstance(spec, Bounded):
        raise ValueError("make_gaussian_actor: distribution='tanh_normal' needs a Bounded action spec")
    return ProbabilisticActor(module, in_keys=["loc", "scale"], out_keys=["action"], spec=spec,
                              distribution_class=TanhNormal,
                              distribution_kwargs={"low": spec.space.low, "high": spec.space.high,
                                                   "tanh_loc": False},
                              return_log_prob=True, default_interaction_type=InteractionType.RANDOM)


def actor_params(actor: nn.Module, detach: bool = False) -> dict[str, torch.Tensor]:
    """The actor's parameters by name (the live ``nn.Parameter`` s, or detached copies)."""
    return {k: (v.detach() if detach else v) for k, v in actor.named_parameters()}


class _LogProb(nn.Module):
    """``(td) ↦ log π(td[action] | td)``: ``functional_call`` target for a ``ProbabilisticActor``."""

    def __init__(self, actor: nn.Module, action_key: NestedKey):
        super().__init__()
        self.actor = actor
        self.action_key = action_key

    def forward(self, td: TensorDictBase) -> torch.Tensor:
        return self.actor.get_dist(td).log_prob(td.get(self.action_key))


def actor_log_prob(actor: nn.Module, params: Mapping[str, torch.Tensor], td: TensorDictBase,
                   action_key: NestedKey = "action") -> torch.Tensor:
    """``log π_params(a | s)`` of a ``ProbabilisticActor`` over ``td``'s batch, the actor's parameters
    replaced by ``params`` (names as ``actor.named_parameters()``; ``torch.func.functional_call``, so the
    result is differentiable w.r.t. ``params``).

    Examples:
        >>> from tensordict import TensorDict
        >>> actor = make_gaussian_actor(2, 2, layers=[8])
        >>> td = TensorDict({"observation": torch.zeros(4, 2), "action": torch.zeros(4, 2)}, [4])
        >>> p = {k: torch.zeros_like(v) for k, v in actor_params(actor).items()}  # mean 0, std 1
        >>> round(float(actor_log_prob(actor, p, td)[0]), 4)  # log N(0; 0, I_2) = -log(2π)
        -1.8379
    """
    wrapper = _LogProb(actor, action_key)
    return functional_call(wrapper, {f"actor.{k}": v for k, v in params.items()}, (td,), strict=False)


# ---------------------------------------------------------------------------------------------- adaptation
def inner_objective(log_prob: torch.Tensor, advantage: torch.Tensor, sample_log_prob: torch.Tensor | None = None,
                    estimator: str = "lvc") -> torch.Tensor:
    """The inner step's surrogate, to be maximised (its gradient is the policy gradient):

    * ``"vpg"``: ``J = mean[log π_θ(a|s) A]`` (MAML's and E-MAML's). Its Hessian ``mean[∇²log π A]``
      lacks the ``∇log π ∇log πᵀ A`` term of the true one.
    * ``"lvc"``: ``J = mean[π_θ(a|s) / π_θo(a|s) A]`` with ``π_θo`` the sampling policy
      (``sample_log_prob``; default ``⊥log π_θ``, i.e. on-policy): ProMP's low-variance curvature estimator
      (Rothfuss et al. 2019, eq. 13). At ``θ = θo`` its gradient equals the VPG's and its Hessian is
      ``mean[(∇²log π + ∇log π ∇log πᵀ) A]``, the per-step (low-variance) estimate of the true one.

    Examples:
        >>> lp, adv = torch.tensor([-1.0, -2.0]), torch.tensor([1.0, -1.0])
        >>> float(inner_objective(lp, adv, estimator="vpg")), float(inner_objective(lp, adv, estimator="lvc"))
        (0.5, 0.0)
    """
    if estimator == "vpg":
        return (log_prob * advantage).mean()
    if estimator == "lvc":
        old = log_prob.detach() if sample_log_prob is None else sample_log_prob
        return (torch.exp(log_prob - old) * advantage).mean()
    raise ValueError(f"inner_objective: estimator must be one of {', '.join(INNER_ESTIMATORS)}, got {estimator!r}")


def adapt(actor: nn.Module, params: Mapping[str, torch.Tensor], batch: TensorDictBase, *, inner_lr: float = 0.1,
          inner_steps: int = 1, estimator: str = "lvc", first_order: bool = False,
          action_key: NestedKey = "action",
          advantage_key: NestedKey = "advantage", sample_log_prob_key: NestedKey = "action_log_prob"
          ) -> dict[str, torch.Tensor]:
    """``inner_steps`` gradient-ascent steps ``θ_{k+1} = θ_k + α ∇_θ J^in(batch, θ_k)`` (``α = inner_lr``,
    ``J^in``: :func:`inner_objective` of ``estimator``) on one task's ``batch`` (its ``action``,
    ``advantage`` and, for ``"lvc"``, the sampling ``action_log_prob``). The gradients come from
    ``torch.func.grad``: with ``params`` that require grad (the actor's own parameters), the result is
    differentiable w.r.t. them, second-order terms included (``first_order=True`` drops them: FOMAML).
    Steps after the first reuse the same data (for ``"lvc"`` importance-weighted by ``π_θk / π_θo``).
    Use it under ``torch.func.vmap`` for a batch of tasks (see :class:`ProMPLoss`).

    Examples:
        >>> from tensordict import TensorDict
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <...>
        >>> actor = make_gaussian_actor(1, 1, layers=[])
        >>> td = TensorDict({"observation": torch.zeros(64, 1)}, [64])
        >>> td = actor(td)  # sampled actions and their log-probs
        >>> td["advantage"] = td["action"].squeeze(-1)  # larger actions are better
        >>> theta = actor_params(actor, detach=True)
        >>> new = adapt(actor, theta, td, inner_lr=0.5)
        >>> bool(new["module.0.module.0.0.bias"] > theta["module.0.module.0.0.bias"])  # the mean moved up
        True
    """
    if estimator not in INNER_ESTIMATORS:
        raise ValueError(f"adapt: estimator must be one of {', '.join(INNER_ESTIMATORS)}, got {estimator!r}")
    _positive("adapt", "inner_lr", inner_lr)
    _positive("adapt", "inner_steps", inner_steps, integer=True)
    advantage = batch.get(advantage_key)
    sample_lp = batch.get(sample_log_prob_key) if estimator == "lvc" else None
    if advantage.shape != batch.batch_size:
        advantage = advantage.reshape(batch.batch_size)

    def objective(p):
        lp = actor_log_prob(actor, p, batch, action_key)
        return inner_objective(lp, advantage, sample_lp, estimator)

    params = dict(params)
    for _ in range(inner_steps):
        g = grad(objective)(params)
        params = {k: v + inner_lr * (g[k].detach() if first_order else g[k]) for k, v in params.items()}
    return params


class TaskAdaptedPolicy(nn.Module):
    """Acts with one parameter set per task in a batched env whose ``T·M`` sub-envs are task-major
    (sub-env ``j`` runs task ``j // M``): the actor's forward under ``params[name][j // M]``
    (``torch.func.vmap`` over tasks of ``functional_call`` for the distribution's parameters, then one
    independent draw per sub-env from the actor's distribution, and its ``action_log_prob``).
    ``params``: ``{name: [T, *shape]}``, e.g. ``vmap(adapt, ...)``'s output. The exploration type
    (``set_exploration_type``) applies as for the actor itself.

    Examples:
        >>> from tensordict import TensorDict
        >>> actor = make_gaussian_actor(2, 2, layers=[8])
        >>> p = {k: torch.stack([v.detach()] * 3) for k, v in actor.named_parameters()}  # 3 tasks
        >>> out = TaskAdaptedPolicy(actor, p)(TensorDict({"observation": torch.zeros(6, 2)}, [6]))  # M = 2
        >>> out["action"].shape
        torch.Size([6, 2])
    """

    def __init__(self, actor: nn.Module, params: Mapping[str, torch.Tensor]):
        super().__init__()
        self.actor = actor
        self.params = {k: v.detach() for k, v in params.items()}
        sizes = {v.shape[0] for v in self.params.values()}
        if len(sizes) != 1:
            raise ValueError(f"TaskAdaptedPolicy: params must share their leading (task) size, got "
                             f"{sorted(sizes)}")
        self.num_tasks = sizes.pop()

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        n = td.batch_size[0]
        if n % self.num_tasks:
            raise ValueError(f"TaskAdaptedPolicy: {n} sub-envs do not split into {self.num_tasks} tasks")
        keys = list(self.actor.in_keys)
        inputs = td.select(*keys).reshape(self.num_tasks, n // self.num_tasks)

        def dist_params(p, x):
            return functional_call(self.actor, p, (x,))

        # the distribution's parameters per task under vmap (deterministic: vmap cannot draw per-sample
        # randomness here), then one draw per sub-env from the actor's own distribution
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            out = vmap(dist_params, in_dims=(0, 0))(self.params, inputs).reshape(n)
        dist = self.actor.build_dist_from_params(out)
        action_key = self.actor.out_keys[0] if "action" not in self.actor.out_keys else "action"
        if exploration_type() in (ExplorationType.RANDOM, None):
            out.set(action_key, dist.sample())
        if "action_log_prob" in out.keys():
            out.set("action_log_prob", dist.log_prob(out.get(action_key)))
        for key in out.keys(True, True):
            if key not in keys:
                td.set(key, out.get(key))
        return td


# ---------------------------------------------------------------------------------------------- advantages
def linear_feature_baseline(observation: torch.Tensor, returns: torch.Tensor, reg: float = 1e-5) -> torch.Tensor:
    """A per-task value baseline fitted by ridge regression of the returns ``[T, M, H]`` on the features
    ``(s, s², t, t², t³, 1)`` (``s`` clipped to ±10, ``t`` = step / 100) of that task's ``M`` trajectories,
    as the linear feature baseline of rllab / ProMP (solved in float64). Returns the fitted values
    ``[T, M, H]`` in the returns' dtype.

    Examples:
        >>> obs = torch.zeros(1, 2, 5, 1)
        >>> ret = (torch.arange(5.0) / 100).expand(1, 2, 5)  # returns linear in time: fitted exactly
        >>> torch.allclose(linear_feature_baseline(obs, ret), ret, atol=1e-3)
        True
    """
    T, M, H = returns.shape
    dtype = torch.float32 if returns.device.type == "mps" else torch.float64  # (MPS has no float64)
    o = observation.reshape(T, M, H, -1).clamp(-10.0, 10.0).to(dtype)
    t = (torch.arange(H, device=returns.device, dtype=dtype) / 100.0).expand(T, M, H).unsqueeze(-1)
    feats = torch.cat([o, o.square(), t, t.square(), t.pow(3), torch.ones_like(t)], -1).reshape(T, M * H, -1)
    y = returns.reshape(T, M * H, 1).to(dtype)
    eye = torch.eye(feats.shape[-1], dtype=dtype, device=feats.device)
    gram = feats.transpose(1, 2) @ feats
    rhs = feats.transpose(1, 2) @ y
    coef = None
    for scale in (1.0, 10.0, 100.0, 1e3, 1e4):  # rllab: raise the ridge until the solve is finite
        coef = torch.linalg.solve(gram + reg * scale * eye, rhs)
        if bool(torch.isfinite(coef).all()):
            break
    return (feats @ coef).reshape(T, M, H).to(returns.dtype)


def task_advantages(reward: torch.Tensor, observation: torch.Tensor, gamma: float = 0.99,
                    baseline: str = "linear", normalize: bool = True, eps: float = 1e-8) -> torch.Tensor:
    """Advantages ``A_t = R_t − b(s_t, t)`` of ``T`` tasks × ``M`` trajectories × ``H`` steps: discounted
    returns-to-go ``R_t = Σ_{j≥t} γ^{j−t} r_j`` (GAE with ``λ = 1``, as ProMP) minus
    :func:`linear_feature_baseline` (``baseline="linear"``) or nothing (``"none"``), standardised over each
    task's ``M·H`` samples (``normalize``). ``reward``: ``[T, M, H]`` (or ``[T, M, H, 1]``).

    Examples:
        >>> r = torch.tensor([[[0.0, 1.0], [1.0, 0.0]]])  # 1 task, 2 trajectories of 2 steps
        >>> task_advantages(r, torch.zeros(1, 2, 2, 1), gamma=1.0, baseline="none", normalize=False)
        tensor([[[1., 1.],
                 [1., 0.]]])
    """
    if baseline not in ("linear", "none"):
        raise ValueError(f"task_advantages: baseline must be one of linear, none, got {baseline!r}")
    r = reward.reshape(reward.shape[:3])
    ret = torch.zeros_like(r)
    acc = torch.zeros_like(r[..., 0])
    for t in range(r.shape[-1] - 1, -1, -1):
        acc = r[..., t] + gamma * acc
        ret[..., t] = acc
    adv = ret - linear_feature_baseline(observation, ret) if baseline == "linear" else ret
    if normalize:
        flat = adv.reshape(adv.shape[0], -1)
        adv = ((flat - flat.mean(-1, keepdim=True)) / (flat.std(-1, keepdim=True) + eps)).reshape(adv.shape)
    return adv


# ---------------------------------------------------------------------------------------------- losses
class _GradientMetaLoss(LossModule):
    """What ProMP and E-MAML share: the data layout, the differentiable adaptation under ``vmap`` over
    tasks and the clipped likelihood-ratio outer objective."""

    @dataclass
    class _AcceptedKeys:
        """Keys read: ``pre`` / ``post`` (the sub-tensordicts of pre- and post-update data), and inside
        them ``action``, ``sample_log_prob`` (the sampling policy's log-prob), ``advantage``, ``reward``."""

        pre: NestedKey = "pre"
        post: NestedKey = "post"
        action: NestedKey = "action"
        sample_log_prob: NestedKey = "action_log_prob"
        advantage: NestedKey = "advantage"
        reward: NestedKey = ("next", "reward")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    estimator = "lvc"

    def __init__(self, actor_network: ProbabilisticActor, *, inner_lr: float = 0.1, inner_steps: int = 1,
                 clip_epsilon: float = 0.3, first_order: bool = False):
        super().__init__()
        owner = type(self).__name__
        self.inner_lr = float(_positive(owner, "inner_lr", inner_lr))
        self.inner_steps = int(_positive(owner, "inner_steps", inner_steps, integer=True))
        self.clip_epsilon = float(_positive(owner, "clip_epsilon", clip_epsilon))
        self.first_order = bool(first_order)
        self.actor_network = actor_network
        self._set_in_keys()

    def _set_in_keys(self):
        k = self.tensor_keys
        obs = list(self.actor_network.in_keys)
        keys = []
        for part in (k.pre, k.post):
            for key in [*obs, k.action, k.sample_log_prob, k.advantage, k.reward]:
                keys.append((part, *((key,) if isinstance(key, str) else key)))
        self.in_keys = keys

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self._set_in_keys()

    def _flat(self, td: TensorDictBase, part: NestedKey) -> TensorDictBase:
        sub = td.get(part)
        if sub.batch_dims < 2:
            raise ValueError(f"{type(self).__name__}: td[{part!r}] must have a batch [T, n] or [T, M, H] (tasks "
                             f"first), got {tuple(sub.batch_size)}")
        return sub.reshape(sub.batch_size[0], -1)

    def _adapted(self, params, pre: TensorDictBase):
        k = self.tensor_keys

        def one_task(p, data):
            return adapt(self.actor_network, p, data, inner_lr=self.inner_lr, inner_steps=self.inner_steps,
                         estimator=self.estimator, first_order=self.first_order, action_key=k.action,
                         advantage_key=k.advantage, sample_log_prob_key=k.sample_log_prob)

        return vmap(one_task, in_dims=(None, 0))(params, pre)

    def _log_prob(self, params, data: TensorDictBase, batched: bool) -> torch.Tensor:
        k = self.tensor_keys
        if not batched:
            return actor_log_prob(self.actor_network, params, data, k.action)
        return vmap(lambda p, d: actor_log_prob(self.actor_network, p, d, k.action), in_dims=(0, 0))(params, data)

    def _outer(self, params, pre: TensorDictBase, post: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """``J^CLIP(θ') = mean[min(r A', clip(r, 1 ± ε) A')]``, ``r = π_θ'(a'|s') / π_θo'(a'|s')`` on the
        post-update data (``θo'``: the adapted parameters that sampled it)."""
        k = self.tensor_keys
        adapted = self._adapted(params, pre)
        lp = self._log_prob(adapted, post, batched=True)
        adv = post.get(k.advantage).reshape(lp.shape)
        ratio = torch.exp(lp - post.get(k.sample_log_prob).reshape(lp.shape))
        eps = self.clip_epsilon
        surrogate = torch.min(ratio * adv, ratio.clamp(1.0 - eps, 1.0 + eps) * adv)
        info = {"ratio": ratio.detach().mean(),
                "clip_fraction": ((ratio.detach() - 1.0).abs() > eps).float().mean()}
        return surrogate.mean(), info


class ProMPLoss(_GradientMetaLoss):
    """ProMP's meta-objective (Rothfuss, Lee, Clavera, Asfour & Abbeel, "ProMP: Proximal Meta-Policy
    Search", ICLR 2019), to be minimised:

    ``L(θ) = −mean_T J^CLIP_T(θ'_T) + η mean_T KL(π_θo || π_θ)``, ``θ'_T = θ + α ∇_θ J^LVC_T(θ)``

    with ``J^LVC`` the low-variance curvature inner surrogate (:func:`inner_objective` ``"lvc"``, its
    likelihood ratio against the pre-update sampling policy ``π_θo``), ``J^CLIP`` the clipped
    likelihood-ratio objective on the post-update data (PPO's, ratio against the adapted sampling policy)
    and the KL penalty ``η = kl_coef`` on the pre-update policy, estimated from the pre-update samples as
    ``mean[(ρ − 1) − log ρ]``, ``ρ = π_θ / π_θo`` (unbiased, non-negative). Call it for several outer steps
    on one batch, as ProMP does (5 in the paper): the ratios then move away from 1.

    Why a ``LossModule``: the output is TorchRL's (``loss_objective``, ``loss_kl``; ``ratio``,
    ``clip_fraction``, ``kl`` not trained on), ``backward()`` of the sum gives the meta-gradient (second
    order, through :func:`adapt`'s ``torch.func.grad`` under ``vmap`` over tasks).

    Args:
        actor_network: a ``ProbabilisticActor`` (e.g. :func:`make_gaussian_actor`).
        inner_lr: ``α`` (ProMP: 0.1).
        inner_steps: inner gradient steps on the pre-update data (ProMP: 1).
        clip_epsilon: ``ε`` (ProMP: 0.3).
        kl_coef: ``η`` (ProMP: 5e-4, fixed).
        first_order: drop the second-order terms (the adaptation's Jacobian).

    Examples:
        >>> from tensordict import TensorDict
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <...>
        >>> actor = make_gaussian_actor(2, 2, layers=[16])
        >>> def data(T=3, n=10):  # pre- or post-update samples of T tasks
        ...     td = actor(TensorDict({"observation": torch.randn(T, n, 2)}, [T, n]))
        ...     td["advantage"] = torch.randn(T, n)
        ...     td["next", "reward"] = torch.randn(T, n, 1)
        ...     return td.detach()
        >>> loss = ProMPLoss(actor)
        >>> out = loss(TensorDict({"pre": data(), "post": data()}, [3]))
        >>> sorted(out.keys())
        ['clip_fraction', 'kl', 'loss_kl', 'loss_objective', 'ratio']
        >>> (out["loss_objective"] + out["loss_kl"]).backward()  # the meta-gradient
        >>> actor.module[0].module[1].log_std.grad.shape
        torch.Size([2])
    """

    estimator = "lvc"

    def __init__(self, actor_network: ProbabilisticActor, *, inner_lr: float = 0.1, inner_steps: int = 1,
                 clip_epsilon: float = 0.3, kl_coef: float = 5e-4, first_order: bool = False):
        super().__init__(actor_network, inner_lr=inner_lr, inner_steps=inner_steps, clip_epsilon=clip_epsilon,
                         first_order=first_order)
        self.kl_coef = _nonnegative("ProMPLoss", "kl_coef", kl_coef)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k = self.tensor_keys
        pre, post = self._flat(tensordict, k.pre), self._flat(tensordict, k.post)
        params = actor_params(self.actor_network)
        objective, info = self._outer(params, pre, post)
        log_rho = self._log_prob(params, pre.reshape(-1), batched=False) - pre.get(k.sample_log_prob).reshape(-1)
        kl = (torch.exp(log_rho) - 1.0 - log_rho).mean()
        return TensorDict({"loss_objective": -objective, "loss_kl": self.kl_coef * kl, "kl": kl.detach(), **info},
                          batch_size=[])


class EMAMLLoss(_GradientMetaLoss):
    """E-MAML's meta-objective (Stadie, Yang, Houthooft, Chen, Duan, Wu, Abbeel & Sutskever, "Some
    Considerations on Learning to Explore via Meta-Reinforcement Learning", 2018), to be minimised:

    ``L(θ) = −mean_T J^CLIP_T(θ'_T) − λ mean_T mean_{pre} min(ρ Â'_T, clip(ρ, 1 ± ε) Â'_T)``,
    ``θ'_T = θ + α ∇_θ J^VPG_T(θ)``, ``ρ = π_θ(a|s) / π_θo(a|s)`` on the pre-update samples.

    The first term is MAML's (VPG inner step, :func:`inner_objective` ``"vpg"``; the same clipped outer
    objective as :class:`ProMPLoss` so the two differ only in the estimator and the extra term). The second
    is E-MAML's exploration term: its gradient at ``θ = θo`` is ``λ mean_T[mean_pre ∇log π_θ(a|s) · Â'_T]``,
    the score function of the pre-update trajectories times the task's post-update return, so that the
    sampling distribution of the pre-update episode gets credit for what the adaptation achieves.
    ``Â'_T`` is the task's mean post-update reward standardised over the batch's tasks (a baseline and a
    scale, which keep the term's expectation's direction); ``λ = exploration_coef``; the ``1/(M H)`` of the
    mean over a task's samples is folded into ``λ``. Needs at least 2 tasks. The term is written as a
    clipped likelihood ratio, like the outer objective, rather than ``log π · Â'``: the same gradient at
    the sampling policy, and the same trust region over several outer steps on one batch. On a sparse
    reward keep ``λ`` small: with ``λ = 1`` (either form) our point-robot runs lost every reward within
    10 meta-iterations and never recovered; ``λ = 0.1`` learns (docs/gradient_meta.md).

    Output: ``loss_objective``, ``loss_exploration``; ``ratio``, ``clip_fraction`` (not trained on).

    Examples:
        >>> from tensordict import TensorDict
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <...>
        >>> actor = make_gaussian_actor(2, 2, layers=[16])
        >>> def data(T=3, n=10):
        ...     td = actor(TensorDict({"observation": torch.randn(T, n, 2)}, [T, n]))
        ...     td["advantage"] = torch.randn(T, n)
        ...     td["next", "reward"] = torch.randn(T, n, 1)
        ...     return td.detach()
        >>> out = EMAMLLoss(actor, exploration_coef=1.0)(TensorDict({"pre": data(), "post": data()}, [3]))
        >>> sorted(out.keys())
        ['clip_fraction', 'loss_exploration', 'loss_objective', 'ratio']
    """

    estimator = "vpg"

    def __init__(self, actor_network: ProbabilisticActor, *, inner_lr: float = 0.1, inner_steps: int = 1,
                 clip_epsilon: float = 0.3, exploration_coef: float = 1.0, first_order: bool = False):
        super().__init__(actor_network, inner_lr=inner_lr, inner_steps=inner_steps, clip_epsilon=clip_epsilon,
                         first_order=first_order)
        self.exploration_coef = _nonnegative("EMAMLLoss", "exploration_coef", exploration_coef)

    def exploration_weights(self, post: TensorDictBase) -> torch.Tensor:
        """``Â'_T``: each task's mean post-update reward, standardised over the tasks ``[T]``."""
        r = post.get(self.tensor_keys.reward).reshape(post.batch_size[0], -1).mean(-1)
        if r.numel() < 2:
            raise ValueError(f"EMAMLLoss: the exploration term standardises the post-update returns over the "
                             f"tasks and needs at least 2 tasks per batch, got {r.numel()}")
        return ((r - r.mean()) / (r.std() + 1e-8)).detach()

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k = self.tensor_keys
        pre, post = self._flat(tensordict, k.pre), self._flat(tensordict, k.post)
        params = actor_params(self.actor_network)
        objective, info = self._outer(params, pre, post)
        out = {"loss_objective": -objective}
        if self.exploration_coef > 0:
            weights = self.exploration_weights(post).unsqueeze(-1)
            lp = self._log_prob(params, pre.reshape(-1), batched=False).reshape(pre.batch_size)
            rho = torch.exp(lp - pre.get(k.sample_log_prob).reshape(lp.shape))
            eps = self.clip_epsilon
            term = torch.min(rho * weights, rho.clamp(1.0 - eps, 1.0 + eps) * weights)
            out["loss_exploration"] = -self.exploration_coef * term.mean()
        else:
            out["loss_exploration"] = torch.zeros((), device=objective.device)
        return TensorDict({**out, **info}, batch_size=[])
