"""variBAD (and RL², oracle, belief-oracle) with PPO on the gridworld, against exact Bayes-optimal values.

    brl run varibad [agent=varibad|rl2|oracle|belief_oracle] [env=gridworld|gridworld3] [seed=S]
                    [frames=N] [time_limit_minutes=M] [resume=PATH] [logger.backend=wandb|csv|tensorboard|none]

Each iteration collects one whole trial (k episodes of H steps) in each of ``num_envs`` sub-envs, runs
PPO (TorchRL's ``ClipPPOLoss`` with GAE) on the hyper-state, then ``vae.updates`` ELBO steps on trials
sampled from a TorchRL replay buffer of whole trials. Evaluation logs the undiscounted return of each
episode 1..k (and ``eval.extra_episodes`` beyond k) next to the exact Bayes-optimal and oracle values
computed from the env definition; results go to ``output_dir/<run>/`` (eval.csv, curves.png,
belief.png, checkpoint.pt) and to the logger.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from torchrl.modules import set_recurrent_mode
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

from brl_torchrl.loggers import check_logger_config, finish_logger, log_image, make_logger
from brl_torchrl.results import write_csv_atomic

# Absolute imports: the recipe runs the same through `brl run varibad` and as a script.
from brl_recipes.varibad.references import reference_values
from brl_recipes.varibad.utils import (
    check_config,
    env_rng_state,
    make_agent,
    make_env,
    make_prior,
    make_vae_buffer,
    per_episode_returns,
    save_checkpoint,
    set_env_rng_state,
    trials_of,
)
from brl_recipes.varibad.visualise import belief_figure, curves_figure

# Options of a run that a resumed run may change; everything else comes from the checkpoint.
RESUMABLE = ("frames", "time_limit_minutes", "progress", "plot", "resume", "logger")


class NonFiniteLoss(RuntimeError):
    pass


def _check_finite(losses: dict, where: str, iteration: int) -> None:
    for name, value in losses.items():
        if not torch.isfinite(value).all():
            raise NonFiniteLoss(f"{where} loss term {name!r} is {float(value.detach())} at iteration {iteration}; "
                                f"stopping (the last good checkpoint is kept)")


def ppo_update(agent, batch, cfg, iteration: int) -> dict:
    """``ppo.epochs`` passes of ``ppo.minibatches`` clipped-PPO steps over the batch ``[N, T]``."""
    p = cfg.ppo
    with torch.no_grad(), set_recurrent_mode(agent.recurrent):
        agent.advantage(batch)
    data = batch.exclude("next")
    if not agent.recurrent:  # frames are independent samples; RL² keeps whole trials for BPTT
        data = data.reshape(-1)
    params = list(agent.ppo.parameters())
    sums = {}
    n = 0
    for _ in range(p.epochs):
        for idx in torch.randperm(data.shape[0]).chunk(p.minibatches):
            with set_recurrent_mode(agent.recurrent):
                loss = agent.ppo(data[idx])
            terms = {k: loss[k] for k in ("loss_objective", "loss_critic", "loss_entropy")}
            _check_finite(terms, "PPO", iteration)
            total = sum(terms.values())
            agent.ppo_optim.zero_grad(set_to_none=True)
            total.backward()
            torch.nn.utils.clip_grad_norm_(params, p.max_grad_norm)
            agent.ppo_optim.step()
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            n += 1
    return {f"train/{k}": v / n for k, v in sums.items()}


def vae_update(agent, buffer, cfg, iteration: int) -> dict:
    """``vae.updates`` ELBO steps on trials sampled from the buffer."""
    if agent.vae_loss is None or len(buffer) < cfg.vae.batch_trials:
        return {}
    sums = {}
    for _ in range(cfg.vae.updates):
        loss = agent.vae_loss(buffer.sample())
        terms = {k: v for k, v in loss.items() if k.startswith("loss_")}
        _check_finite(terms, "VAE", iteration)
        agent.vae_optim.zero_grad(set_to_none=True)
        sum(terms.values()).backward()
        agent.vae_optim.step()
        for k, v in loss.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach())
    return {f"vae/{k}": v / cfg.vae.updates for k, v in sums.items()}


def evaluate(agent, eval_env, cfg, goals: torch.Tensor | None = None) -> torch.Tensor:
    """Mean undiscounted return of each episode ``1 … k + extra`` over the eval env's sub-envs: fresh
    tasks from the prior, or the given ``goals`` (one per sub-env)."""
    episodes = cfg.env.episodes + cfg.eval.extra_episodes
    mode = ExplorationType.DETERMINISTIC if cfg.eval.exploration == "deterministic" else ExplorationType.RANDOM
    with torch.no_grad(), set_exploration_type(mode):
        td = eval_env.reset()
        if goals is not None:
            base = eval_env.base_env
            base.set_tasks(base.prior.task_for_goals(goals))
            td["task"] = base.current_tasks()
        td = eval_env.rollout(episodes * cfg.env.horizon, agent.policy, auto_reset=False, tensordict=td,
                              break_when_any_done=False)
    return per_episode_returns(td, episodes).mean(0).cpu()


def _load_resume(cfg):
    ckpt = torch.load(str(cfg.resume), map_location="cpu", weights_only=False)
    # The checkpoint's options win; options added to the recipe since then take the current defaults.
    saved = OmegaConf.merge(cfg, OmegaConf.create(ckpt["config"]))
    for key in RESUMABLE:
        saved[key] = cfg[key]
    return saved, ckpt


def run(cfg):
    check_config(cfg)
    check_logger_config(cfg.logger)
    ckpt = None
    if cfg.resume is not None:
        cfg, ckpt = _load_resume(cfg)
        check_config(cfg)
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    device = torch.device(cfg.device)
    prior = make_prior(cfg)
    agent = make_agent(cfg, prior, device)
    env = agent.attach(make_env(cfg, cfg.num_envs, cfg.env.episodes, cfg.seed, device))
    eval_episodes = cfg.env.episodes + cfg.eval.extra_episodes
    eval_env = agent.attach(make_env(cfg, cfg.eval.trials, eval_episodes, cfg.seed + 7919, device))
    buffer = make_vae_buffer(cfg, device) if agent.vae_loss is not None else None
    refs = reference_values(prior, cfg.env.horizon, cfg.env.episodes, eval_episodes)

    run_name = f"{cfg.agent}-{cfg.env.name}{cfg.env.size}-seed{cfg.seed}"
    out_dir = Path(cfg.output_dir) / run_name
    ckpt_path = out_dir / "checkpoint.pt"
    T = cfg.env.horizon * cfg.env.episodes
    frames_per_iter = cfg.num_envs * T
    iterations = max(1, math.ceil(float(cfg.frames) / frames_per_iter))
    start, frames, wall, history = 0, 0, 0.0, []
    if ckpt is not None:
        agent.load_state_dict(ckpt["agent"])
        if buffer is not None:
            buffer.load_state_dict(ckpt["buffer"])
        set_env_rng_state(env, ckpt["env_rng"])
        set_env_rng_state(eval_env, ckpt["eval_env_rng"])
        torch.set_rng_state(ckpt["torch_rng"])
        start, frames, wall, history = ckpt["iteration"], ckpt["frames"], ckpt["wall"], ckpt["history"]

    logger = make_logger(cfg.logger, run_name, OmegaConf.to_container(cfg, resolve=True))

    def checkpoint(iteration):
        save_checkpoint(ckpt_path, {
            "config": OmegaConf.to_container(cfg, resolve=True), "iteration": iteration, "frames": frames,
            "wall": wall, "history": history, "agent": agent.state_dict(),
            "buffer": buffer.state_dict() if buffer is not None else None,
            "env_rng": env_rng_state(env), "eval_env_rng": env_rng_state(eval_env),
            "torch_rng": torch.get_rng_state(),
        })

    def log_metrics(metrics, step):
        if logger is not None:
            for k, v in metrics.items():
                logger.log_scalar(k, float(v), step=step)

    def do_eval(iteration, env_=None, goals=None):
        env_ = eval_env if env_ is None else env_
        returns = evaluate(agent, env_, cfg, goals)
        row = {"iteration": iteration, "frames": frames, "wall_s": round(wall, 2), "trials": env_.batch_size[0]}
        row.update({f"episode_{e + 1}": round(float(r), 4) for e, r in enumerate(returns)})
        history.append(row)
        log_metrics({f"eval/episode_{e + 1}": r for e, r in enumerate(returns)}, frames)
        return returns

    log_metrics({f"reference/{name}/episode_{e + 1}": v for name, vals in refs.items()
                 for e, v in enumerate(vals)}, 0)
    limit_s = None if cfg.time_limit_minutes is None else 60.0 * float(cfg.time_limit_minutes)
    bar = tqdm(total=iterations, initial=start, disable=not cfg.progress, desc=run_name)
    losses = {}
    it = start
    try:
        while it < iterations and (limit_s is None or wall < limit_s):
            t0 = time.perf_counter()
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                batch = env.rollout(T, agent.policy, auto_reset=True, break_when_any_done=False)
            if buffer is not None:
                buffer.extend(trials_of(batch))
            losses = ppo_update(agent, batch, cfg, it)
            losses.update(vae_update(agent, buffer, cfg, it))
            it += 1
            frames += frames_per_iter
            wall += time.perf_counter() - t0
            train_return = float(batch["next", "reward"].sum((1, 2)).mean())
            if it % 10 == 0 or it == iterations:
                log_metrics({**losses, "train/trial_return": train_return, "train/fps": frames / max(wall, 1e-9)},
                            frames)
            if it % cfg.eval.interval == 0:
                returns = do_eval(it)
                bar.set_postfix(ep=" ".join(f"{float(r):.2f}" for r in returns[: cfg.env.episodes]))
            if it % cfg.checkpoint.interval == 0:
                checkpoint(it)
            bar.update(1)
    except NonFiniteLoss as err:
        bar.close()
        finish_logger(logger)
        raise RuntimeError(f"{run_name}: {err}; checkpoint: {ckpt_path if ckpt_path.exists() else 'none yet'}") \
            from None
    bar.close()
    checkpoint(it)
    # The reported figures: a final evaluation with every goal equally often (about eval.final_trials
    # trials; with the deterministic policy and dynamics one trial per goal would already be exact).
    goals = prior.goal_cells.repeat(max(1, round(cfg.eval.final_trials / len(prior.goal_cells)))).to(device)
    final_env = agent.attach(make_env(cfg, len(goals), eval_episodes, cfg.seed + 15485863, device))
    do_eval(it, final_env, goals)
    final = history[-1]
    fps = frames / max(wall, 1e-9)
    lines = [f"{run_name}: {frames:.3g} frames in {wall:.0f} s ({fps:.0f} frames/s, whole loop)"]
    for e in range(eval_episodes):
        tag = "" if e < cfg.env.episodes else "  (beyond k)"
        lines.append(f"  episode {e + 1}: {final[f'episode_{e + 1}']:7.3f}   Bayes-optimal "
                     f"{refs['bayes_optimal'][e]:7.3f}   oracle {refs['oracle'][e]:7.3f}   posterior sampling "
                     f"{refs['posterior_sampling'][e]:7.3f}{tag}")
    print("\n".join(lines))
    out_dir.mkdir(parents=True, exist_ok=True)
    header = list(dict.fromkeys(k for row in history for k in row))
    write_csv_atomic(out_dir / "eval.csv", header, [[row.get(h, "") for h in header] for row in history])
    if cfg.plot:
        curves = curves_figure(history, refs, cfg.env.episodes, title=run_name)
        curves.savefig(out_dir / "curves.png", dpi=110)
        log_image(logger, "eval/curves", out_dir / "curves.png", frames)
        if agent.kind == "varibad":
            fig = belief_figure(agent, cfg, seed=cfg.seed)
            fig.savefig(out_dir / "belief.png", dpi=110)
            log_image(logger, "eval/belief", out_dir / "belief.png", frames)
    log_metrics({"final/fps": fps, **{f"final/episode_{e + 1}": final[f"episode_{e + 1}"]
                                      for e in range(eval_episodes)}}, frames)
    finish_logger(logger)
    return {"history": history, "fps": fps, "frames": frames, "wall": wall, "losses": losses,
            "references": refs, "out_dir": out_dir}


if __name__ == "__main__":  # pragma: no cover
    import hydra

    hydra.main(config_path=".", config_name="config", version_base=None)(run)()
