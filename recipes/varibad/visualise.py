"""Pictures of a run: per-episode learning curves, and variBAD's belief beside the exact posterior."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from brl_recipes.varibad.utils import eval_exploration, make_env, rollout_trial  # noqa: E402
from brl_torchrl.beliefs import GoalPosterior  # noqa: E402

__all__ = ["curves_figure", "belief_figure", "belief_trajectory"]


def curves_figure(history, refs, episodes: int, title: str = ""):
    """Evaluation return of each episode against training frames, with the exact reference values."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    frames = [row["frames"] for row in history]
    n_eval = len(refs["bayes_optimal"])
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for e in range(n_eval):
        c = colors[e % len(colors)]
        style = "-" if e < episodes else ":"
        ax.plot(frames, [row[f"episode_{e + 1}"] for row in history], style, color=c, label=f"episode {e + 1}")
        if e < episodes:
            ax.axhline(refs["bayes_optimal"][e], color=c, ls="--", lw=0.8)
    ax.axhline(refs["oracle"][0], color="k", ls="-.", lw=0.8, label="oracle (exact)")
    ax.plot([], [], "k--", lw=0.8, label="Bayes-optimal (exact)")
    ax.set_xlabel("training frames")
    ax.set_ylabel("undiscounted return")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


@torch.no_grad()
def belief_trajectory(agent, cfg, seed: int = 0):
    """One evaluation trial: positions ``[T+1, 2]``, variBAD's goal probabilities ``[T+1, S]`` (the
    reward decoder's per-cell success probabilities at the posterior mean, normalised over cells), the
    exact posterior ``[T+1, S]`` and the goal cell."""
    env = make_env(cfg, 1, cfg.env.episodes, seed + 104729, torch.device(cfg.device), agent)
    env.append_transform(GoalPosterior(agent.prior))
    td = rollout_trial(env, agent.policy, cfg.env.horizon * cfg.env.episodes, eval_exploration(cfg))[0]
    means = torch.cat([td["belief_mean"][:1], td["next", "belief_mean"]], 0)
    decoder = agent.vae_loss.reward_decoder
    probs = decoder.probabilities(means)
    probs = probs / probs.sum(-1, keepdim=True)
    exact = torch.cat([td["goal_posterior"][:1], td["next", "goal_posterior"]], 0)
    pos = torch.cat([td["observation"][:1], td["next", "final_observation"]], 0)
    goal = int(td["task"][0].item())
    return pos.cpu(), probs.cpu(), exact.cpu(), goal


def belief_figure(agent, cfg, seed: int = 0, columns: int = 12):
    """A grid of pictures of one evaluation trial: row 1 the decoder's goal probabilities, row 2 the
    exact posterior, at ``columns`` steps spread over the trial, with the path so far and the goal."""
    pos, probs, exact, goal = belief_trajectory(agent, cfg, seed)
    L = cfg.env.size
    T = probs.shape[0] - 1
    steps = sorted({round(i * T / (columns - 1)) for i in range(columns)})
    fig, axes = plt.subplots(2, len(steps), figsize=(1.35 * len(steps), 3.0), squeeze=False)
    gx, gy = divmod(goal, L)
    for j, t in enumerate(steps):
        for i, (grid, name) in enumerate(((probs, "variBAD"), (exact, "exact"))):
            ax = axes[i][j]
            ax.imshow(grid[t].reshape(L, L).T, origin="lower", cmap="Blues", vmin=0, vmax=grid[t].max().item())
            e0 = max(t - 1, 0) // cfg.env.horizon * cfg.env.horizon  # first step of t's inner episode
            path = torch.cat([pos[:1], pos[e0 + 1: t + 1]]) if e0 else pos[: t + 1]
            ax.plot(path[:, 0], path[:, 1], "-", color="orange", lw=1)
            ax.plot(path[-1, 0], path[-1, 1], "o", color="red", ms=3)
            ax.plot(gx, gy, "*", color="gold", ms=7, mec="k", mew=0.4)
            ax.set_xticks([])
            ax.set_yticks([])
            if j == 0:
                ax.set_ylabel(name, fontsize=8)
            if i == 0:
                ax.set_title(f"t={t} (ep {min(t // cfg.env.horizon + 1, cfg.env.episodes)})", fontsize=7)
    fig.suptitle("goal belief: decoder (top) vs exact posterior (bottom); path in orange, goal ★", fontsize=8)
    fig.tight_layout()
    return fig
