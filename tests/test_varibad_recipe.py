"""The variBAD / RL² recipe: learning on a 3×3 variant, exact resume, clear start-up errors."""
import pytest
import torch

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import varibad_gridworld
from brl_recipes.cli import load_config, main
from brl_recipes.varibad.utils import load_checkpoint
from brl_recipes.varibad.varibad import run

QUICK = ["env=gridworld3", "logger.backend=none", "progress=false", "plot=false", "env.num_envs=32",
         "eval.final_trials=200"]


def _random_policy_return(size=3, horizon=8, episodes=2, n=4000):
    env = TabularBAMDPEnv(varibad_gridworld(size), num_envs=n, episodes_per_trial=episodes, horizon=horizon,
                          observation_mode="coords", seed=0)
    td = env.rollout(horizon * episodes, break_when_any_done=False)
    return float(td["next", "reward"].sum((1, 2)).mean()) / episodes


def test_short_varibad_run_on_3x3_beats_the_uniform_random_policy(tmp_path):
    random_return = _random_policy_return()  # ≈ −0.34 per episode
    cfg = load_config("varibad", QUICK + ["collector.total_frames=6.0e4", "eval.interval=1000",
                                          f"output_dir={tmp_path}"])
    out = run(cfg)
    final = out["history"][-1]
    for e in (1, 2):
        assert final[f"episode_{e}"] > random_return + 0.5, (final, random_return)
    assert out["references"]["oracle"][0] == pytest.approx(6.02, abs=1e-9)  # from the env definition
    run_dir = out["out_dir"]
    assert run_dir.parent == tmp_path and run_dir.name.startswith("varibad_varibad-gridworld3-seed0_")
    assert (run_dir / "eval.csv").exists() and (run_dir / ".hydra" / "config.yaml").exists()


# a small HalfCheetahVel (4 sub-envs, 2 episodes of 5 steps): MuJoCo's env state and the PPO input and
# reward normalisation must resume exactly too
CHEETAH = ["env=cheetah_vel", "env.horizon=5", "env.episodes=2", "env.num_envs=4", "network.layers=[16]",
           "vae.hidden_size=16", "vae.tbptt=3", "vae.elbo_subsample=4", "vae.decode_subsample=4",
           "eval.final_trials=2", "logger.backend=none", "progress=false", "plot=false"]


@pytest.mark.parametrize("agent, env", [("varibad", "gridworld3"), ("rl2", "gridworld3"),
                                        ("varibad", "cheetah_vel")])
def test_checkpoint_then_resume_gives_the_same_next_losses(tmp_path, agent, env):
    recipe = "rl2" if agent == "rl2" else "varibad"
    per_iter = 32 * 16 if env == "gridworld3" else 4 * 10
    common = (QUICK if env == "gridworld3" else CHEETAH) + [
        "eval.interval=1", "eval.trials=16" if env == "gridworld3" else "eval.trials=2", "checkpoint.interval=1"]
    if agent == "varibad":  # (RL² reads no vae.* option)
        common.append("vae.batch_trials=8" if env == "gridworld3" else "vae.batch_trials=2")
    total = "collector.total_frames"
    straight = run(load_config(recipe, common + [f"{total}={3 * per_iter}", f"output_dir={tmp_path / 'a'}"]))
    first = run(load_config(recipe, common + [f"{total}={2 * per_iter}", f"output_dir={tmp_path / 'b'}"]))
    ckpt = first["out_dir"] / "checkpoint.pt"
    assert load_checkpoint(ckpt)["iteration"] == 2
    # the options restated on the command line (``overrides``): only the budget differs from the checkpoint's
    overrides = common + [f"{total}={3 * per_iter}", f"resume={ckpt}", f"output_dir={tmp_path / 'b'}"]
    resumed = run(load_config(recipe, overrides), overrides)
    assert resumed["out_dir"] != first["out_dir"]  # a resumed run writes into its own run directory
    assert resumed["frames"] == straight["frames"] == 3 * per_iter
    assert resumed["losses"].keys() == straight["losses"].keys() and straight["losses"]
    for k, v in straight["losses"].items():
        assert resumed["losses"][k] == pytest.approx(v, rel=1e-6, abs=1e-7), k
    strip = [{k: v for k, v in row.items() if k != "wall_s"} for row in straight["history"]]
    assert [{k: v for k, v in row.items() if k != "wall_s"} for row in resumed["history"]] == strip


@pytest.mark.parametrize("override, message", [
    ("vae.latent_dim=0", "vae.latent_dim=0: must be an integer >= 1"),
    ("vae.latent_dim=-2", "vae.latent_dim=-2: must be an integer >= 1"),
    ("env.name=maze", "env.name='maze': must be one of gridworld"),
    ("logger.backend=mlflow", "logger.backend='mlflow': must be one of"),
    ("agent=pearl", "agent='pearl': must be one of"),
    ("vae.kl_to=next", "vae.kl_to='next': must be one of"),
    ("loss.clip_value=0", "loss.clip_value=0.0: must be a number > 0"),
    ("network.init=xavier", "network.init='xavier': must be one of default, normc"),
    ("resume=/nonexistent/checkpoint.pt", "no such checkpoint file"),
])
def test_bad_config_fails_at_start_up_and_writes_nothing(tmp_path, capsys, override, message):
    out = tmp_path / "out"
    code = main(["run", "varibad", override, f"output_dir={out}", "logger.backend=none", "progress=false"]
                if not override.startswith("logger") else ["run", "varibad", override, f"output_dir={out}"])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("recipe, extra, override, message", [
    ("rl2", [], "vae.latent_dim=50", "vae.latent_dim: agent=rl2 does not read vae.*"),
    ("varibad", ["agent=oracle"], "vae.kl_weight=0.5", "vae.kl_weight: agent=oracle does not read vae.*"),
    ("varibad", [], "rl2.hidden_size=512", "rl2.hidden_size: agent=varibad does not read rl2.*"),
])
def test_options_of_another_agent_are_refused(tmp_path, capsys, recipe, extra, override, message):
    """A command-line option of another agent's group was accepted and changed nothing (the parameter counts
    of rl2.hidden_size=64 and 512 under variBAD were the same)."""
    out = tmp_path / "out"
    assert main(["run", recipe, *extra, override, f"output_dir={out}", "logger.backend=none",
                 "progress=false"]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_unknown_env_config_group(capsys):
    assert main(["run", "varibad", "env=maze"]) == 2
    assert "env" in capsys.readouterr().err


def test_a_non_finite_loss_stops_the_run_naming_the_term_and_keeps_the_last_checkpoint(tmp_path, monkeypatch):
    from brl_torchrl.losses import VariBADLoss

    original = VariBADLoss.forward
    calls = {"n": 0}

    def poisoned(self, td):
        out = original(self, td)
        calls["n"] += 1
        if calls["n"] > 3:  # iteration 2's first VAE update (3 updates per iteration)
            out["loss_reward"] = out["loss_reward"] * float("nan")
        return out

    monkeypatch.setattr(VariBADLoss, "forward", poisoned)
    cfg = load_config("varibad", QUICK + ["collector.total_frames=5000", "checkpoint.interval=1",
                                          "vae.batch_trials=8", f"output_dir={tmp_path}"])
    with pytest.raises(RuntimeError, match="VAE loss term 'loss_reward' is nan at iteration 1"):
        run(cfg)
    (run_dir,) = tmp_path.iterdir()
    ckpt = load_checkpoint(run_dir / "checkpoint.pt")
    assert ckpt["iteration"] == 1


def test_annealed_lr_falls_linearly_with_the_larger_of_frames_and_time_used(tmp_path):
    import torch

    from brl_recipes.varibad.varibad import Progress, set_annealed_lr

    cfg = load_config("varibad", QUICK + ["optim.anneal_lr=true", "time_limit_minutes=30"])
    optim = torch.optim.Adam([torch.zeros(1, requires_grad=True)], lr=1.0)
    assert set_annealed_lr(optim, cfg, Progress(iteration=1, wall=900.0), 10) == pytest.approx(7e-4 * 0.5)
    assert set_annealed_lr(optim, cfg, Progress(iteration=8, wall=60.0), 10) == pytest.approx(7e-4 * 0.2)
    assert optim.param_groups[0]["lr"] == pytest.approx(7e-4 * 0.2)
    # a 3-iteration run: the last update (after 2 of 3 iterations) uses lr / 3
    out = run(load_config("varibad", QUICK + ["optim.anneal_lr=true", "collector.total_frames=1536",
                                              "eval.interval=1000", f"output_dir={tmp_path}"]))
    assert out["losses"]["train/lr"] == pytest.approx(7e-4 / 3)


def test_entropy_schedule_moves_each_episodes_coefficient_linearly_over_the_run(tmp_path):
    """``loss.entropy_coef_episodes_end``: coefficient e is c0[e] + f (c1[e] − c0[e]), f the fraction of the
    run done (the larger of frames and time, as for the annealed lr); the last update of a 3-iteration run
    has f = 2/3."""
    from brl_recipes.varibad.tasks import env_info
    from brl_recipes.varibad.utils import make_agent, make_prior
    from brl_recipes.varibad.varibad import Progress, set_entropy_schedule

    schedule = ["loss.entropy_coef_episodes=[0.1,0.01]", "loss.entropy_coef_episodes_end=[0.01,0.04]"]
    cfg = load_config("varibad", QUICK + schedule + ["time_limit_minutes=30"])
    agent = make_agent(cfg, make_prior(cfg), "cpu", env_info(cfg))
    assert set_entropy_schedule(agent.ppo, cfg, Progress(iteration=1, wall=900.0), 10) == pytest.approx(
        [0.055, 0.025])
    assert set_entropy_schedule(agent.ppo, cfg, Progress(iteration=10, wall=2000.0), 10) == pytest.approx(
        [0.01, 0.04])
    assert agent.ppo.episode_entropy_coeffs.tolist() == pytest.approx([0.01, 0.04])
    out = run(load_config("varibad", QUICK + schedule + ["collector.total_frames=1536", "eval.interval=1000",
                                                         f"output_dir={tmp_path}"]))
    assert out["losses"]["train/entropy_coef_episode_1"] == pytest.approx(0.1 - 0.09 * 2 / 3)
    assert out["losses"]["train/entropy_coef_episode_2"] == pytest.approx(0.01 + 0.03 * 2 / 3)


def test_noisy_first_episodes_leave_those_episodes_out_of_ppo(tmp_path):
    """``collector.noisy_first_episodes=0.5``: the collected batch marks the first episode of the first half
    of the sub-envs off-policy (``policy_sample`` False), PPO's buffer holds exactly the other samples, the
    evaluation policy is the agent's own, and a short run trains."""
    from brl_recipes.varibad.varibad import build, make_collector, ppo_update

    cfg = load_config("varibad", QUICK + ["collector.noisy_first_episodes=0.5", "collector.noisy_epsilon=1.0"])
    setup = build(cfg)
    batch = next(iter(make_collector(setup, 1)))
    mask, episode = batch["policy_sample"], batch["episode"].reshape(batch.shape)
    rows = torch.arange(32)[:, None].expand(batch.shape) < 16
    assert torch.equal(mask, ~(rows & (episode == 0)))
    assert (~mask).sum() == 16 * cfg.env.horizon
    # epsilon 1: every action of a noisy episode is a uniform draw, so about 1/5 of them are action 0
    noisy_actions = batch["action"][~mask]
    assert 0.05 < (noisy_actions == 0).float().mean() < 0.4
    ppo_update(setup.agent, batch, cfg, 0, setup.ppo_buffer)
    assert len(setup.ppo_buffer) == int(mask.sum())
    assert setup.agent.policy is setup.agent.actor  # evaluation acts without the noise
    out = run(load_config("varibad", QUICK + ["collector.noisy_first_episodes=0.25", "collector.total_frames=1024",
                                              "eval.interval=1000", f"output_dir={tmp_path}"]))
    assert out["losses"]["train/loss_objective"] == out["losses"]["train/loss_objective"]  # finite


@pytest.mark.parametrize("recipe, overrides, share", [
    ("varibad", [], 0.25), ("varibad", ["agent=oracle"], 0.0), ("varibad", ["agent=belief_oracle"], 0.0),
    ("rl2", [], 0.0), ("varibad", ["env=gridworld3"], 0.0), ("varibad", ["env=point_robot"], 0.0)])
def test_noisy_first_episodes_are_variBADs_default_on_the_5x5_gridworld_only(recipe, overrides, share):
    cfg = load_config(recipe, overrides)
    assert cfg.collector.noisy_first_episodes == share and cfg.collector.noisy_epsilon == 0.5


@pytest.mark.parametrize("backend", ["multiprocess", "distributed"])
def test_noisy_first_episodes_with_worker_processes_give_each_worker_its_share(backend, monkeypatch, free_ports):
    """``collector.backend=multiprocess`` or ``distributed`` (torch.distributed, ``mp`` launcher, on
    127.0.0.1): each of the 2 workers steps 16 sub-envs and marks the first episode of its first 4 (a
    quarter) off-policy; the batch joins the workers' rows in order."""
    import brl_recipes.varibad.varibad as recipe

    if backend == "distributed":
        dist = torch.distributed
        if not (dist.is_available() and dist.is_gloo_available()):
            pytest.skip("torch.distributed (gloo) is not available")
        make = recipe.make_meta_collector
        monkeypatch.setattr(recipe, "make_meta_collector", lambda *a, **kw: make(*a, tcp_port=free_ports(), **kw))
    cfg = load_config("varibad", QUICK + ["collector.noisy_first_episodes=0.25", "collector.noisy_epsilon=1.0",
                                          f"collector.backend={backend}", "collector.workers=2"])
    setup = recipe.build(cfg)
    collector = recipe.make_collector(setup, 1)
    try:
        batch = next(iter(collector))
    finally:
        collector.shutdown()
    mask, episode = batch["policy_sample"].reshape(32, -1), batch["episode"].reshape(32, -1)
    rows = (torch.arange(32) % 16 < 4)[:, None]
    assert torch.equal(mask, ~(rows & (episode == 0)))
    assert (~mask).sum() == 8 * cfg.env.horizon


def test_normc_init_is_the_references_policy_initialisation():
    """``network.init=normc``: hidden layers of actor and critic have rows of norm 5/3 (tanh's gain) and
    zero biases, the logits layer is orthogonal with gain 0.01 (a near-uniform first policy), the critic's
    output layer keeps PyTorch's initialisation; ``default`` changes nothing."""
    import torch
    from torch import nn

    from brl_recipes.varibad.tasks import env_info
    from brl_recipes.varibad.utils import make_agent, make_prior

    def linears(module):
        return [m for m in module.modules() if isinstance(m, nn.Linear)]

    agents = {}
    for init in ("default", "normc"):
        torch.manual_seed(0)
        cfg = load_config("varibad", QUICK + [f"network.init={init}"])
        agents[init] = make_agent(cfg, make_prior(cfg), "cpu", env_info(cfg))
    ref = agents["normc"]
    for module in (ref.actor, ref.critic):
        *hidden, last = linears(module)[-3:]  # the embeddings (if any) come first; the heads' two hidden layers
        for lin in hidden:
            torch.testing.assert_close(lin.weight.norm(dim=1), torch.full((lin.out_features,), 5 / 3))
            assert bool((lin.bias == 0).all())
    logits = linears(ref.actor)[-1].weight
    torch.testing.assert_close(logits @ logits.T, 1e-4 * torch.eye(logits.shape[0]))  # orthogonal rows x 0.01
    default_critic_out = linears(agents["default"].critic)[-1]
    assert not bool((linears(ref.critic)[-1].bias == 0).all())  # left at PyTorch's default
    assert default_critic_out.weight.abs().max() > 0.01
    assert float(linears(agents["default"].actor)[-1].weight.abs().max()) > 0.05  # default: not the reference's


def test_clip_value_reaches_torchrls_clipped_critic_loss(tmp_path):
    """``loss.clip_value`` (the reference's clipped value loss) is ClipPPOLoss's ``clip_value``: the
    critic's prediction may move at most that far from the collected one; off (None) by default."""
    from brl_recipes.varibad.utils import make_agent, make_prior
    from brl_recipes.varibad.tasks import env_info

    for value, expected in (("null", None), ("0.05", 0.05)):
        cfg = load_config("varibad", QUICK + [f"loss.clip_value={value}"])
        agent = make_agent(cfg, make_prior(cfg), "cpu", env_info(cfg))
        got = agent.ppo.clip_value
        assert (got is None) if expected is None else float(got) == pytest.approx(expected)
    out = run(load_config("varibad", QUICK + ["loss.clip_value=0.05", "collector.total_frames=1024",
                                              "eval.interval=1000", f"output_dir={tmp_path}"]))
    assert 0.0 <= out["losses"]["train/value_clip_fraction"] <= 1.0


def test_vae_gradient_clipping_and_subsample_scaling_reach_the_vae_update(monkeypatch):
    """``vae.max_grad_norm`` clips the encoder's and the decoders' gradients apart (the reference's
    encoder_max_grad_norm / decoder_max_grad_norm), every VAE update; ``vae.rescale_subsamples`` and
    ``vae.kl_trials`` are VariBADLoss's."""
    import torch

    from brl_recipes.varibad.tasks import env_info
    from brl_recipes.varibad.utils import make_agent, make_prior
    from brl_recipes.varibad.varibad import vae_update

    for value in ("true", "false"):
        cfg = load_config("varibad", QUICK + [f"vae.rescale_subsamples={value}"])
        agent = make_agent(cfg, make_prior(cfg), "cpu", env_info(cfg))
        assert agent.vae_loss.rescale_subsamples is (value == "true")
    for value in ("mean", "sum"):
        cfg = load_config("varibad", QUICK + [f"vae.kl_trials={value}"])
        assert make_agent(cfg, make_prior(cfg), "cpu", env_info(cfg)).vae_loss.kl_trials == value
    cfg = load_config("varibad", QUICK + ["vae.max_grad_norm=0.25", "vae.updates=2"])
    agent = make_agent(cfg, make_prior(cfg), "cpu", env_info(cfg))
    env = TabularBAMDPEnv(make_prior(cfg), num_envs=cfg.vae.batch_trials, episodes_per_trial=cfg.env.episodes,
                          horizon=cfg.env.horizon, observation_mode="coords", seed=0)
    trials = env.rollout(cfg.env.horizon * cfg.env.episodes, break_when_any_done=False)

    class Buffer:
        def __len__(self):
            return cfg.vae.batch_trials

        def sample(self):
            return trials

    calls, real = [], torch.nn.utils.clip_grad_norm_

    def record(params, max_norm, *a, **kw):
        params = list(params)
        calls.append(({id(p) for p in params}, float(max_norm)))
        return real(params, max_norm, *a, **kw)

    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", record)
    vae_update(agent, Buffer(), cfg, 0)
    enc = {id(p) for p in agent.vae_loss.encoder.parameters()}
    dec = {id(p) for p in agent.vae_loss.parameters()} - enc
    assert calls == [(enc, 0.25), (dec, 0.25)] * 2


def test_entropy_coefficients_per_episode_reach_the_ppo_loss(tmp_path):
    """``loss.entropy_coef_episodes`` makes the PPO loss an ``EpisodeEntropyPPOLoss`` with those
    coefficients (null: TorchRL's ClipPPOLoss with ``loss.entropy_coef``), and a short run trains with it:
    the collected batches carry each frame's inner episode."""
    from torchrl.objectives import ClipPPOLoss

    from brl_recipes.varibad.tasks import env_info
    from brl_recipes.varibad.utils import make_agent, make_prior
    from brl_torchrl.losses import EpisodeEntropyPPOLoss

    cfg = load_config("varibad", QUICK)
    agent = make_agent(cfg, make_prior(cfg), "cpu", env_info(cfg))
    assert type(agent.ppo) is ClipPPOLoss and float(agent.ppo.entropy_coeff) == pytest.approx(0.01)
    cfg = load_config("varibad", QUICK + ["loss.entropy_coef_episodes=[0.05,0.01]"])
    agent = make_agent(cfg, make_prior(cfg), "cpu", env_info(cfg))
    assert isinstance(agent.ppo, EpisodeEntropyPPOLoss)
    assert agent.ppo.episode_entropy_coeffs.tolist() == pytest.approx([0.05, 0.01])
    for agent_name in ("varibad", "rl2"):
        out = run(load_config(agent_name, QUICK + ["loss.entropy_coef_episodes=[0.05,0.01]",
                                                   "collector.total_frames=1024", "eval.interval=1000",
                                                   f"output_dir={tmp_path / agent_name}"]))
        assert out["losses"]["train/loss_entropy"] < 0


@pytest.mark.parametrize("shifted", [False, True])
def test_inner_episode_gae_is_the_references_time_limit_recursion(shifted):
    """``loss.gae_cut_inner``: the advantage of the reference's storage, written out here step by step
    (``gae = (δ + γλ·mask·gae)·bad_mask``, a time limit at every inner-episode end), on a hand-made
    trial of two 3-step episodes and a value that is a known function of the observation."""
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule

    from brl_recipes.varibad.utils import InnerEpisodeGAE

    gamma, lmbda = 0.9, 0.8
    value_net = TensorDictModule(lambda x: 2.0 * x + 1.0, in_keys=["obs"], out_keys=["state_value"])
    obs = torch.tensor([0.3, -0.5, 1.2, 0.0, 0.7, -1.1, 0.4]).view(1, 7, 1)  # s_0 .. s_6
    reward = torch.tensor([0.5, -0.2, 1.0, 0.3, -0.7, 0.9]).view(1, 6, 1)
    inner = torch.tensor([0, 0, 1, 0, 0, 1], dtype=torch.bool).view(1, 6, 1)  # episode ends at t = 2, 5
    trial_end = torch.tensor([0, 0, 0, 0, 0, 1], dtype=torch.bool).view(1, 6, 1)
    td = TensorDict({"obs": obs[:, :6], "next": {"obs": obs[:, 1:], "reward": reward, "done": trial_end,
                                                 "terminated": torch.zeros_like(trial_end),
                                                 "truncated": trial_end, "inner_done": inner}}, [1, 6])
    InnerEpisodeGAE(gamma=gamma, lmbda=lmbda, value_network=value_net, average_gae=False, shifted=shifted)(td)
    v = (2.0 * obs + 1.0).view(-1).tolist()
    r, end, done = reward.view(-1).tolist(), inner.view(-1).tolist(), trial_end.view(-1).tolist()
    gae, want = 0.0, [0.0] * 6
    for t in reversed(range(6)):  # the reference's recursion (online_storage.py, proper time limits)
        mask, bad = 1.0 - done[t], 1.0 - end[t]
        delta = r[t] + gamma * v[t + 1] * mask - v[t]
        gae = (delta + gamma * lmbda * mask * gae) * bad
        want[t] = gae
    torch.testing.assert_close(td["advantage"].view(-1), torch.tensor(want))
    torch.testing.assert_close(td["value_target"].view(-1), torch.tensor(want) + torch.tensor(v[:6]))
    assert td["advantage"][0, 2].item() == 0.0 and td["advantage"][0, 5].item() == 0.0
    assert want[1] != 0.0 and want[4] != 0.0  # the steps before an end keep their own δ


def test_gae_cut_inner_reaches_the_agent():
    from torchrl.objectives.value import GAE

    from brl_recipes.varibad.utils import InnerEpisodeGAE, make_agent, make_prior

    for flag, cls in ((False, GAE), (True, InnerEpisodeGAE)):
        cfg = load_config("varibad", ["env=gridworld3", f"loss.gae_cut_inner={str(flag).lower()}"])
        agent = make_agent(cfg, make_prior(cfg), "cpu")
        assert type(agent.advantage) is cls


def test_a_gridworld_vae_without_a_reward_decoder_trains_and_skips_the_belief_picture(tmp_path, capsys):
    """``vae.decode_reward=false`` with the task decoder: the belief picture reads the reward decoder's goal
    probabilities, so it is not drawn (and says so); the run, its curves and its figures are complete."""
    over = [o for o in QUICK if o != "plot=false"] + ["collector.total_frames=2000", "eval.interval=1000",
                                                      "eval.final_trials=8", "vae.decode_reward=false",
                                                      "vae.decode_task=true", f"output_dir={tmp_path}"]
    out = run(load_config("varibad", over))
    assert "vae/loss_task" in out["losses"] and "vae/loss_reward" not in out["losses"]
    assert (out["out_dir"] / "curves.png").stat().st_size > 0
    assert not (out["out_dir"] / "belief.png").exists()
    assert "belief.png not drawn: it shows the reward decoder's goal probabilities" in capsys.readouterr().out
