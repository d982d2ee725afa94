"""Gradient-based meta-RL losses (ProMP, E-MAML): meta-gradients against finite differences of an explicit
adaptation, the LVC estimator's value and curvature, E-MAML's exploration term, and bad input."""
from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torch.func import hessian, jacrev
from torchrl.data import Bounded, Categorical, OneHot
from torchrl.envs.utils import ExplorationType, set_exploration_type

from brl_torchrl.losses.gradient_meta import (EMAMLLoss, ProMPLoss, TaskAdaptedPolicy, actor_log_prob,
                                              actor_params, adapt, inner_objective, make_gaussian_actor,
                                              task_advantages)

W, B, LOG_STD = "module.0.module.0.0.weight", "module.0.module.0.0.bias", "module.0.module.1.log_std"
ALPHA, EPS, ETA = 0.3, 0.3, 0.05


def linear_actor(obs_dim=2, action_dim=1, seed=0):
    """A linear-Gaussian policy ``a ~ N(W s + b, exp(log_std)²)`` in float64."""
    torch.manual_seed(seed)
    actor = make_gaussian_actor(obs_dim, action_dim, layers=[]).double()
    with torch.no_grad():
        actor_params(actor)[LOG_STD].fill_(-0.3)
    return actor


def gaussian_log_prob(p, obs, act):
    """The linear-Gaussian log-density written out by hand (independent of the library's code)."""
    loc = obs @ p[W].T + p[B]
    log_std = p[LOG_STD]
    z = (act - loc) / log_std.exp()
    return (-0.5 * z.square() - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def make_data(actor, T=3, n=7, seed=1):
    """Pre- and post-update samples of ``T`` tasks; the post-update sampling log-probs are perturbed so the
    outer likelihood ratios are not all 1 (but stay inside the clip range)."""
    g = torch.Generator().manual_seed(seed)
    parts = {}
    for part in ("pre", "post"):
        obs = torch.randn(T, n, 2, generator=g, dtype=torch.float64)
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            td = actor(TensorDict({"observation": obs}, [T, n]))
        td = td.select("observation", "action", "action_log_prob")
        td["advantage"] = torch.randn(T, n, generator=g, dtype=torch.float64)
        td["next", "reward"] = torch.randn(T, n, 1, generator=g, dtype=torch.float64)
        if part == "post":
            noise = 0.05 * torch.randn(T, n, generator=g, dtype=torch.float64)
            td["action_log_prob"] = td["action_log_prob"] + noise
        parts[part] = td
    return TensorDict(parts, [T])


def explicit_objective(theta, data, estimator, kl_coef=0.0, exploration_coef=0.0):
    """The meta-loss computed by explicitly adapting each task with ``torch.autograd.grad`` of the
    hand-written log-density: ``−mean_T J^CLIP(θ'_T) + η KL + E-MAML term``."""
    T = data.batch_size[0]
    total = 0.0
    p = {k: v.detach().clone().requires_grad_(True) for k, v in theta.items()}
    for i in range(T):
        pre, post = data["pre"][i], data["post"][i]
        lp = gaussian_log_prob(p, pre["observation"], pre["action"])
        if estimator == "lvc":
            j_in = (torch.exp(lp - pre["action_log_prob"]) * pre["advantage"]).mean()
        else:
            j_in = (lp * pre["advantage"]).mean()
        g = torch.autograd.grad(j_in, list(p.values()), create_graph=True)
        adapted = {k: v + ALPHA * gk for (k, v), gk in zip(p.items(), g, strict=True)}
        lp_post = gaussian_log_prob(adapted, post["observation"], post["action"])
        ratio = torch.exp(lp_post - post["action_log_prob"])
        adv = post["advantage"]
        total = total - torch.min(ratio * adv, ratio.clamp(1 - EPS, 1 + EPS) * adv).mean() / T
    pre_all = data["pre"].reshape(-1)
    log_rho = gaussian_log_prob(p, pre_all["observation"], pre_all["action"]) - pre_all["action_log_prob"]
    total = total + kl_coef * (log_rho.exp() - 1 - log_rho).mean()
    if exploration_coef:
        r = data["post", "next", "reward"].reshape(T, -1).mean(-1)
        w = (r - r.mean()) / (r.std() + 1e-8)
        lp = gaussian_log_prob(p, data["pre", "observation"], data["pre", "action"])
        rho = torch.exp(lp - data["pre", "action_log_prob"])
        w = w.unsqueeze(-1)
        total = total - exploration_coef * torch.min(rho * w, rho.clamp(1 - EPS, 1 + EPS) * w).mean()
    return total


def library_gradient(loss, actor, data):
    actor.zero_grad(set_to_none=True)
    out = loss(data)
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    return {k: v.grad.clone() for k, v in actor.named_parameters()}


LOSSES = {
    "promp": (lambda actor: ProMPLoss(actor, inner_lr=ALPHA, clip_epsilon=EPS, kl_coef=ETA), "lvc", ETA, 0.0),
    "emaml": (lambda actor: EMAMLLoss(actor, inner_lr=ALPHA, clip_epsilon=EPS, exploration_coef=0.7), "vpg",
              0.0, 0.7),
}


@pytest.mark.parametrize("agent", list(LOSSES))
def test_the_meta_gradient_through_the_adaptation_matches_central_finite_differences(agent):
    make, estimator, kl_coef, exploration_coef = LOSSES[agent]
    actor = linear_actor()
    data = make_data(actor)
    got = library_gradient(make(actor), actor, data)
    theta = actor_params(actor, detach=True)
    # the explicit objective is the library's value at theta
    with torch.no_grad():
        out = make(actor)(data)
    assert float(sum(v for k, v in out.items() if k.startswith("loss_"))) == pytest.approx(
        float(explicit_objective(theta, data, estimator, kl_coef, exploration_coef)), rel=1e-10)
    h = 1e-6
    for name, value in theta.items():
        fd = torch.zeros_like(value)
        for idx in range(value.numel()):
            plus, minus = dict(theta), dict(theta)
            e = torch.zeros_like(value).reshape(-1)
            e[idx] = h
            plus[name], minus[name] = value + e.reshape(value.shape), value - e.reshape(value.shape)
            f_plus = explicit_objective(plus, data, estimator, kl_coef, exploration_coef)
            f_minus = explicit_objective(minus, data, estimator, kl_coef, exploration_coef)
            fd.reshape(-1)[idx] = (f_plus - f_minus) / (2 * h)
        torch.testing.assert_close(got[name], fd, rtol=1e-6, atol=1e-8)


def test_the_second_order_terms_matter_and_first_order_drops_them():
    actor = linear_actor()
    data = make_data(actor)
    full = library_gradient(ProMPLoss(actor, inner_lr=ALPHA, kl_coef=0.0), actor, data)
    first = library_gradient(ProMPLoss(actor, inner_lr=ALPHA, kl_coef=0.0, first_order=True), actor, data)
    assert (full[W] - first[W]).abs().max() > 1e-3
    # first order: the outer gradient evaluated at the adapted parameters, no d theta' / d theta
    theta = actor_params(actor, detach=True)
    expected = {k: torch.zeros_like(v) for k, v in theta.items()}
    for i in range(3):
        adapted = adapt(actor, theta, data["pre"][i], inner_lr=ALPHA)
        a = {k: v.clone().requires_grad_(True) for k, v in adapted.items()}
        post = data["post"][i]
        ratio = torch.exp(gaussian_log_prob(a, post["observation"], post["action"]) - post["action_log_prob"])
        obj = -torch.min(ratio * post["advantage"], ratio.clamp(0.7, 1.3) * post["advantage"]).mean() / 3
        for k, gk in zip(a, torch.autograd.grad(obj, list(a.values())), strict=True):
            expected[k] += gk
    for k in theta:
        torch.testing.assert_close(first[k], expected[k], rtol=1e-8, atol=1e-10)


def _flat_log_prob(actor, td):
    """Per-sample ``log π`` as a function of the flattened parameter vector."""
    theta = actor_params(actor, detach=True)
    shapes = {k: v.shape for k, v in theta.items()}
    sizes = [v.numel() for v in theta.values()]
    flat = torch.cat([v.reshape(-1) for v in theta.values()])

    def unflatten(x):
        return {k: c.reshape(shapes[k]) for k, c in zip(shapes, torch.split(x, sizes), strict=True)}

    return flat, lambda x: actor_log_prob(actor, unflatten(x), td)


def test_lvc_has_the_policy_gradient_value_and_the_extra_outer_product_curvature():
    actor = linear_actor()
    td = make_data(actor)["pre"][0]
    adv = td["advantage"]
    flat, log_prob = _flat_log_prob(actor, td)
    old = log_prob(flat).detach()

    def vpg(x):
        return inner_objective(log_prob(x), adv, estimator="vpg")

    def lvc(x):
        return inner_objective(log_prob(x), adv, old, estimator="lvc")

    g_vpg, g_lvc = jacrev(vpg)(flat), jacrev(lvc)(flat)
    torch.testing.assert_close(g_lvc, g_vpg, rtol=1e-12, atol=1e-12)  # same first derivative
    # the Hessians: LVC's = VPG's + mean_t[∇log π_t ∇log π_tᵀ A_t]  (∇²π/π = ∇²log π + ∇log π ∇log πᵀ)
    per_sample = jacrev(log_prob)(flat)  # [n, P]
    outer = torch.einsum("n,ni,nj->ij", adv, per_sample, per_sample) / adv.numel()
    h_vpg, h_lvc = hessian(vpg)(flat), hessian(lvc)(flat)
    torch.testing.assert_close(h_lvc - h_vpg, outer, rtol=1e-9, atol=1e-12)
    assert outer.abs().max() > 1e-2  # and the difference is not negligible here
    # the default on-policy LVC (sample log-prob = ⊥log π) is the same estimator
    torch.testing.assert_close(hessian(lambda x: inner_objective(log_prob(x), adv, estimator="lvc"))(flat), h_lvc)


def test_the_emaml_exploration_term_credits_the_pre_update_sampling_distribution():
    actor = linear_actor()
    data = make_data(actor)
    loss = EMAMLLoss(actor, inner_lr=ALPHA, exploration_coef=2.0)
    out = loss(data)
    actor.zero_grad(set_to_none=True)
    out["loss_exploration"].backward()
    got = {k: v.grad.clone() for k, v in actor.named_parameters()}
    # by hand: −λ mean_T[ mean_n ∇log π(a_pre) · Â'_T ], Â' the standardised per-task post-update mean reward
    r = data["post", "next", "reward"].reshape(3, -1).mean(-1)
    w = (r - r.mean()) / (r.std() + 1e-8)  # (the library adds 1e-8 to the std)
    torch.testing.assert_close(loss.exploration_weights(data["post"].reshape(3, -1)), w, rtol=1e-6, atol=1e-8)
    theta = {k: v.detach().clone().requires_grad_(True) for k, v in actor_params(actor).items()}
    score = gaussian_log_prob(theta, data["pre", "observation"], data["pre", "action"]).mean(-1)  # [T]
    manual = torch.autograd.grad(-2.0 * (score * w).mean(), list(theta.values()))
    for (k, _), m in zip(theta.items(), manual, strict=True):
        torch.testing.assert_close(got[k], m, rtol=1e-8, atol=1e-10)
    assert got[W].abs().max() > 1e-3
    # equal post-update returns: no task did better than another, no credit
    data["post", "next", "reward"] = torch.ones_like(data["post", "next", "reward"])
    assert float(EMAMLLoss(actor)(data)["loss_exploration"]) == 0.0
    # the term is what separates E-MAML from MAML: without it, the gradient equals exploration_coef=0's
    without = library_gradient(EMAMLLoss(actor, inner_lr=ALPHA, exploration_coef=0.0), actor, make_data(actor))
    with_ = library_gradient(EMAMLLoss(actor, inner_lr=ALPHA, exploration_coef=1.0), actor, make_data(actor))
    assert (without[W] - with_[W]).abs().max() > 1e-4


def test_adapt_takes_the_inner_steps_and_the_task_adapted_policy_acts_with_each_tasks_parameters():
    actor = linear_actor()
    data = make_data(actor)["pre"][0]
    theta = actor_params(actor, detach=True)
    one = adapt(actor, theta, data, inner_lr=ALPHA, estimator="vpg")
    two = adapt(actor, theta, data, inner_lr=ALPHA, estimator="vpg", inner_steps=2)
    again = adapt(actor, one, data, inner_lr=ALPHA, estimator="vpg")
    for k in theta:
        torch.testing.assert_close(two[k], again[k])
    # two tasks with different means; deterministic: each sub-env acts its own task's mean
    params = {k: torch.stack([v, v]) for k, v in theta.items()}
    params[W] = torch.zeros_like(params[W])
    params[B] = torch.tensor([[1.0], [-2.0]], dtype=torch.float64)
    policy = TaskAdaptedPolicy(actor, params)
    td = TensorDict({"observation": torch.randn(4, 2, dtype=torch.float64)}, [4])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = policy(td.clone())
    assert out["action"].squeeze(-1).tolist() == [1.0, 1.0, -2.0, -2.0]
    with set_exploration_type(ExplorationType.RANDOM):
        out = policy(td.clone())
    loc = torch.tensor([1.0, 1.0, -2.0, -2.0], dtype=torch.float64)
    std = theta[LOG_STD].exp()
    expected = torch.distributions.Normal(loc, std).log_prob(out["action"].squeeze(-1))
    torch.testing.assert_close(out["action_log_prob"], expected)
    with pytest.raises(ValueError, match="do not split into 2 tasks"):
        policy(TensorDict({"observation": torch.zeros(3, 2, dtype=torch.float64)}, [3]))


def test_task_advantages_are_returns_to_go_minus_the_per_task_baseline():
    r = torch.tensor([[[1.0, 0.0, 2.0]]])
    adv = task_advantages(r, torch.zeros(1, 1, 3, 1), gamma=0.5, baseline="none", normalize=False)
    torch.testing.assert_close(adv, torch.tensor([[[1.5, 1.0, 2.0]]]))
    # a baseline that can fit the returns exactly leaves nothing
    obs = torch.randn(2, 3, 4, 1)
    ret_fit = task_advantages(0.01 * torch.ones(2, 3, 4), obs, gamma=0.0, normalize=False)
    assert ret_fit.abs().max() < 1e-3
    norm = task_advantages(torch.randn(2, 3, 4), obs, baseline="none")
    torch.testing.assert_close(norm.reshape(2, -1).mean(-1), torch.zeros(2), atol=1e-6, rtol=0)
    torch.testing.assert_close(norm.reshape(2, -1).std(-1), torch.ones(2), atol=1e-6, rtol=0)


@pytest.mark.parametrize("kwargs, message", [
    ({"inner_lr": 0.0}, "inner_lr must be a finite number > 0, got 0.0"),
    ({"inner_lr": -0.1}, "inner_lr must be a finite number > 0"),
    ({"inner_steps": 0}, "inner_steps must be an integer >= 1, got 0"),
    ({"inner_steps": 1.5}, "inner_steps must be an integer >= 1"),
    ({"clip_epsilon": 0}, "clip_epsilon must be a finite number > 0"),
    ({"kl_coef": -1.0}, "kl_coef must be a finite number >= 0"),
])
def test_bad_loss_settings_are_refused_naming_the_field(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ProMPLoss(linear_actor(), **kwargs)


def test_bad_input_is_refused():
    actor = linear_actor()
    with pytest.raises(ValueError, match="EMAMLLoss: exploration_coef must be a finite number >= 0"):
        EMAMLLoss(actor, exploration_coef=float("nan"))
    with pytest.raises(ValueError, match="at least 2 tasks per batch, got 1"):
        EMAMLLoss(actor)(make_data(actor, T=1))
    flat = TensorDict({"pre": make_data(actor)["pre"].reshape(-1), "post": make_data(actor)["post"].reshape(-1)},
                      [21])
    with pytest.raises(ValueError, match=r"td\['pre'\] must have a batch"):
        ProMPLoss(actor)(flat)
    with pytest.raises(ValueError, match="estimator must be one of vpg, lvc, got 'dice'"):
        inner_objective(torch.zeros(2), torch.zeros(2), estimator="dice")
    with pytest.raises(ValueError, match="adapt: inner_steps must be an integer >= 1, got 0"):
        adapt(actor, actor_params(actor), make_data(actor)["pre"][0], inner_steps=0)
    for spec in (Categorical(4), OneHot(4)):
        with pytest.raises(ValueError, match="the action spec is discrete .* needs continuous"):
            make_gaussian_actor(2, spec)
    with pytest.raises(ValueError, match="distribution must be one of normal, tanh_normal"):
        make_gaussian_actor(2, 2, distribution="beta")


def test_the_tanh_normal_actor_stays_in_bounds_and_its_meta_gradient_runs():
    spec = Bounded(-2.0, 2.0, shape=(3,))
    actor = make_gaussian_actor(2, spec, layers=[8], distribution="tanh_normal", init_log_std=1.0)
    td = actor(TensorDict({"observation": torch.randn(2, 20, 2)}, [2, 20]))
    assert td["action"].abs().max() <= 2.0
    td = td.detach()
    td["advantage"] = torch.randn(2, 20)
    td["next", "reward"] = torch.randn(2, 20, 1)
    out = ProMPLoss(actor)(TensorDict({"pre": td, "post": td.clone()}, [2]))
    (out["loss_objective"] + out["loss_kl"]).backward()
    assert all(torch.isfinite(p.grad).all() for p in actor.parameters())


def test_the_losses_follow_the_actor_to_another_dtype_and_device():
    actor = make_gaussian_actor(2, 1, layers=[4])
    assert all(p.dtype == torch.float32 for p in actor.parameters())
    data = make_data(actor.double()).apply(lambda x: x.float())
    actor.float()
    out = ProMPLoss(actor)(data)
    assert out["loss_objective"].dtype == torch.float32
    dev = "cuda" if torch.cuda.is_available() else "cpu"
    actor.to(dev)
    out = ProMPLoss(actor)(data.to(dev))
    assert out["loss_objective"].device.type == dev
