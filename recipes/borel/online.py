"""Online off-policy variBAD ("online BOReL"): the variBAD VAE and a DQN (gridworld) or SAC (point robot)
on hyper-states, both trained online from a replay buffer of whole trials.

Each iteration collects one trial in each of ``online.num_envs`` sub-envs with the agent acting on
``(s, μ, logvar)`` (the belief updated online by ``VAEBelief``; the DQN ε-greedy, SAC sampling from its
policy, both uniformly random over the first ``online.initial_trials``), stores the trials, then takes
``online.vae_updates`` ELBO steps on sampled trials and ``online.rl_updates`` DQN steps, each on the
transitions of ``online.rl_batch_trials`` sampled trials whose hyper-states are recomputed with the
current encoder (``StateRelabel``: old trials see the belief the encoder gives now, not the one they
were collected with). The agent's settings are the ``train`` group's, the VAE's the ``vae`` group's.

``online.reward`` picks the policy's reward: the rewards collected (``env``), or the belief reward
``R⁺_t = E_{m ~ b_t}[R]`` (:class:`~brl_torchrl.data.BeliefReward`) under the VAE's posterior before each
step (``belief_vae``, ``online.belief_samples`` draws; on the gridworld each draw's Bernoulli heads
normalised into one goal distribution unless ``online.belief_normalise=false``) or under the exact goal
posterior (``belief_exact``, the gridworld only: oracle information, as the BOReL reference's online
gridworld uses). The exact R⁺ depends on a trial alone, so it is computed once, when the trial is stored;
the VAE's changes with the VAE and is recomputed for every sampled batch. Where the Q-target ends
(``train.terminal=goal``) is read from the collected rewards either way. ``online.kl_weight`` sets the
online VAE's KL weight apart from the offline VAE's ``vae.kl_weight``.

``online.belief=exact`` (the gridworld only) replaces the VAE by the exact goal posterior
(:class:`~brl_torchrl.beliefs.GoalPosterior`): the DQN acts on ``(s, b)`` with ``b`` the posterior over the
cells, no VAE is trained, and the hyper-states are stored with the trials. It is oracle information, the
off-policy counterpart of variBAD's belief oracle: it measures what the DQN learns when the belief is
exact, apart from what the VAE's belief allows.

``online.belief=decoded`` (the gridworld only) keeps the VAE but gives the DQN ``(s, q)``, ``q`` the reward
decoder's heads at the posterior mean normalised into a goal distribution over the cells
(:class:`~brl_recipes.borel.agents.DecodedGoalBelief`), in place of ``(μ, logvar)``. ``q`` is a function of
``μ``; what changes is that its coordinates mean the same thing (a probability per cell) while the VAE
trains and its latent space moves under the DQN.
"""
from __future__ import annotations

import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictSequential
from torchrl.data import Categorical, LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType
from torchrl.modules import EGreedyModule
from tqdm import tqdm

from brl_torchrl.beliefs import GoalPosterior, VAEBelief
from brl_torchrl.data import BeliefReward, StateRelabel
from brl_torchrl.loggers import log_image, log_metrics
from brl_torchrl.results import save_figure_atomic, write_csv_atomic

from brl_recipes.borel.agents import (HYPER_STATE, decode_hyper_states, decoded_belief_policy, hyper_state_policy,
                                      mark_terminal)
from brl_recipes.borel.continuous import UniformRandomActions, per_sample_spec
from brl_recipes.borel.tasks import (EXACT_BELIEF_KEY, build_offline_agent, build_vae, evaluate,
                                    goal_belief_error, goal_reward, is_grid, make_base_env, make_prior)
from brl_recipes.varibad.references import reference_values
from brl_recipes.varibad.utils import rollout_trial
from brl_recipes.varibad.visualise import curves_figure

__all__ = ["TRIAL_KEYS", "make_belief_reward", "online"]

TRIAL_KEYS = ["observation", "action", "task", ("next", "observation"), ("next", "final_observation"),
              ("next", "reward"), ("next", "done")]


def make_belief_reward(cfg, vae) -> BeliefReward | None:
    """The :class:`~brl_torchrl.data.BeliefReward` of ``online.reward`` (``None`` for ``env``)."""
    o = cfg.online
    if o.reward == "env":
        return None
    prior = make_prior(cfg)
    if o.reward == "belief_exact":
        return BeliefReward(GoalPosterior(prior))
    rewards = {"goal_reward": float(prior.goal_reward), "step_reward": float(prior.step_reward)} if prior else {}
    gen = torch.Generator(device=cfg.device).manual_seed(cfg.seed + 104729)
    return BeliefReward(vae.reward_decoder, num_samples=o.belief_samples, generator=gen,
                        normalise=bool(o.belief_normalise) and prior is not None, **rewards)


def online(cfg, run_dir: Path, logger, write_stage) -> dict:
    """Train online; evaluate on every goal every ``online.eval_interval`` iterations. Writes
    ``online/`` (weights and manifest), ``online_eval.csv`` and ``online_curves.png``; returns the
    history (frames and per-episode returns)."""
    o, v, dev = cfg.online, cfg.vae, torch.device(cfg.device)
    if o.get("kl_weight") is not None:  # the online VAE's own KL weight
        v = OmegaConf.merge(v, {"kl_weight": float(o.kl_weight)})
    T = cfg.env.horizon * cfg.env.episodes
    grid = is_grid(cfg)
    env = TransformedEnv(make_base_env(cfg, o.num_envs, cfg.env.episodes, cfg.seed))
    exact = o.belief == "exact"  # the exact goal posterior as the policy's belief: no VAE at all
    obs_dim = env.observation_spec["observation"].shape[-1]
    if exact:
        vae = vae_optim = None
        env.append_transform(GoalPosterior(env.base_env.prior))
        belief_keys, in_dim = (EXACT_BELIEF_KEY,), obs_dim + env.base_env.prior.num_states
    else:
        vae = build_vae(cfg, v)
        vae_optim = torch.optim.Adam(vae.parameters(), lr=v.lr)
        env.append_transform(VAEBelief(vae.encoder))
        belief_keys, in_dim = ("belief_mean", "belief_logvar"), obs_dim + 2 * v.latent_dim
    decoder = vae.reward_decoder if o.belief == "decoded" else None  # the policy sees (s, q(mu)) instead
    if decoder is not None:
        in_dim = obs_dim + decoder.num_cells
    agent = build_offline_agent(cfg, cfg.train, in_dim)
    if grid:
        explore = EGreedyModule(Categorical(env.base_env.prior.num_actions, device=dev), eps_init=o.eps_init,
                                eps_end=o.eps_end, annealing_num_steps=1).to(dev)
    else:  # SAC explores by sampling its policy; eps: the probability of a uniform action instead
        space = per_sample_spec(env.action_spec).space
        explore = UniformRandomActions(space.low, space.high).to(dev)
    act = (hyper_state_policy(agent.actor, belief_keys=belief_keys) if decoder is None else
           decoded_belief_policy(agent.actor, decoder))
    policy = TensorDictSequential(act, explore)
    buffer = ReplayBuffer(storage=LazyTensorStorage(o.buffer_trials, device=dev), sampler=RandomSampler())
    # the VAE's hyper-states are recomputed with the current encoder for every batch; the exact ones are
    # a function of the trial alone, stored with it (the next hyper-state: the next observation with the
    # posterior after the step, as StateRelabel builds it on the gridworld)
    next_key = None if grid else "final_observation"
    relabel = None if exact else StateRelabel(vae.encoder, hyperstate_key=HYPER_STATE,
                                              next_hyperstate_observation_key=next_key)
    belief_reward = make_belief_reward(cfg, vae)
    # the exact posterior's R+ is a function of the trial alone too: stored, not redone per batch
    stored_reward = belief_reward is not None and isinstance(belief_reward.belief, GoalPosterior)
    keys = [*TRIAL_KEYS, *([("next", "belief_reward")] if stored_reward else []),
            *([HYPER_STATE, ("next", HYPER_STATE)] if exact else [])]
    terminal_reward = goal_reward(cfg)
    episodes = cfg.env.episodes + cfg.eval.extra_episodes
    refs = reference_values(env.base_env.prior, cfg.env.horizon, cfg.env.episodes, episodes) if grid else {}
    iterations = max(1, int(float(o.frames)) // (o.num_envs * T))
    initial = -(-o.initial_trials // o.num_envs)  # iterations of uniformly random actions, no updates
    history, frames, start = [], 0, time.perf_counter()
    bar = tqdm(range(1, iterations + 1), disable=not cfg.progress, desc="online")
    for it in bar:
        anneal = min(1.0, frames / float(o.eps_frames))
        eps = 1.0 if it <= initial else o.eps_init + anneal * (o.eps_end - o.eps_init)
        explore.eps.fill_(eps)
        td = rollout_trial(env, policy, T, ExplorationType.RANDOM)
        td["task"] = td["next", "task"]
        if stored_reward:
            belief_reward(td)
        if exact:  # the concatenation (s, b) before and after each step, once per trial
            concat = act[0]
            concat(td)
            concat(td["next"])
        buffer.extend(td.select(*keys))
        frames += o.num_envs * T
        logs = {"online/trial_return": float(td["next", "reward"].sum() / o.num_envs), "online/epsilon": eps}
        if it > initial:
            for _ in range(0 if exact else o.vae_updates):
                out = vae(buffer.sample(v.batch_trials))
                loss = sum(val for k, val in out.items() if k.startswith("loss_"))
                vae_optim.zero_grad(set_to_none=True)
                loss.backward()
                vae_optim.step()
                logs["online/vae_loss"] = float(loss.detach())
            for _ in range(o.rl_updates):
                batch = buffer.sample(o.rl_batch_trials)
                batch = batch if relabel is None else relabel(batch)
                if decoder is not None:
                    batch = decode_hyper_states(batch, decoder, obs_dim)
                if belief_reward is not None and not stored_reward:
                    belief_reward(batch)
                batch = mark_terminal(batch.reshape(-1), cfg.train.terminal, terminal_reward)
                if belief_reward is not None:
                    batch.set(("next", "reward"), batch.get(("next", "belief_reward")))
                logs["online/rl_loss"] = agent.update(batch)
        log_metrics(logger, logs, frames)
        if it % o.eval_interval == 0 or it == iterations:
            returns, trials = evaluate(cfg, agent.actor, None if exact else vae.encoder, episodes, cfg.seed + 7919,
                                       return_trials=True, belief_decoder=decoder)
            returns = returns.mean(0)
            row = {"iteration": it, "frames": frames, "wall_s": round(time.perf_counter() - start, 2),
                   **{f"episode_{e + 1}": round(float(r), 4) for e, r in enumerate(returns)}}
            if grid and not exact:  # the VAE's belief against the exact one, on the greedy policy's own trials
                read_outs = {"belief_error": vae.reward_decoder, "belief_error_task": vae.task_decoder}
                for key, read_out in read_outs.items():
                    if read_out is not None:  # the task decoder's p(goal | m) too, with vae.decode_task
                        err = goal_belief_error(read_out, env.base_env.prior, trials[:, :T])
                        row[key] = round(float(err.mean()), 4)
            history.append(row)
            log_metrics(logger, {f"online/eval/{k}": float(val) for k, val in row.items()
                                 if k.startswith(("episode_", "belief_error"))}, frames)
            bar.set_postfix(ep=" ".join(f"{float(r):.2f}" for r in returns[: cfg.env.episodes]))
    header = list(history[0])
    write_csv_atomic(run_dir / "online_eval.csv", header, [[r[h] for h in header] for r in history])
    if cfg.plot:
        algo = "DQN" if grid else "SAC"
        belief = {"exact": ", exact belief", "decoded": ", decoded belief"}.get(o.belief, "")
        title = f"online off-policy variBAD ({algo}{belief})"
        fig = curves_figure(history, refs, cfg.env.episodes, title=title)
        save_figure_atomic(fig, run_dir / "online_curves.png", dpi=110, bbox_inches="tight")
        log_image(logger, "online/curves", run_dir / "online_curves.png", frames)
    info = {"config": OmegaConf.to_container(cfg.online, resolve=True), "history": history,
            "vae_config": OmegaConf.to_container(v, resolve=True),
            "train_config": OmegaConf.to_container(cfg.train, resolve=True),
            "env": OmegaConf.to_container(cfg.env)}
    weights = {"actor": agent.actor.state_dict(), **({} if exact else {"vae": vae.state_dict()})}
    write_stage(run_dir / "online", "online", weights, {}, info)
    return {"history": history, "references": refs, "frames": frames}
