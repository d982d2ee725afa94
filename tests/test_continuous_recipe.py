"""The meta-RL PPO recipes on the continuous families: point robots and MuJoCo meta-tasks with variBAD,
RL², the oracle and the task-agnostic average policy; PPO's reward and input normalisation."""
from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from brl_recipes.cli import load_config
from brl_recipes.varibad.utils import Concat, RewardScaler, RunningNorm, make_agent, make_env
from brl_recipes.varibad.varibad import run

QUICK = ["logger.backend=none", "progress=false", "eval.interval=1", "eval.trials=4", "eval.final_trials=6"]
# a small point robot: 2 episodes of 10 steps, 8 sub-envs, small networks
SMALL_POINT = ["env=point_robot", "env.horizon=10", "env.episodes=2", "env.num_envs=8", "network.layers=[16]",
               "vae.hidden_size=16",
               "vae.batch_trials=4", "vae.elbo_subsample=5", "vae.decode_subsample=5", "rl2.hidden_size=16"]
SMALL_CHEETAH = ["env=cheetah_vel", "env.horizon=5", "env.episodes=2", "env.num_envs=4", "network.layers=[16]",
                 "vae.hidden_size=16", "vae.batch_trials=2", "vae.tbptt=3", "vae.elbo_subsample=4",
                 "vae.decode_subsample=4", "rl2.hidden_size=16", "eval.trials=2", "eval.final_trials=2"]


@pytest.mark.parametrize("agent", ["varibad", "rl2", "oracle", "average"])
def test_every_agent_trains_and_evaluates_on_the_point_robot(tmp_path, agent):
    cfg = load_config("varibad", QUICK + SMALL_POINT + [f"agent={agent}", "collector.total_frames=320",
                                                       f"output_dir={tmp_path}", "plot=false"])
    out = run(cfg)
    final = out["history"][-1]
    assert final["frames"] == 320 and final["trials"] == 6
    assert set(final) >= {"episode_1", "episode_2"} and "episode_3" not in final
    # the sparse reward is in [0, 1] per step: an episode's return lies in [0, H]
    assert all(0.0 <= final[f"episode_{e}"] <= 10.0 for e in (1, 2))
    assert out["references"] == {}  # no exact references for the continuous tasks
    assert out["out_dir"].name.startswith(f"varibad_{agent}-point_robot_sparse-seed0_")
    for k, v in out["losses"].items():
        assert math.isfinite(v), (k, v)
    if agent == "varibad":
        assert {"vae/loss_reward", "vae/loss_kl"} <= set(out["losses"])


def test_per_episode_entropy_coefficients_train_the_tanh_gaussian_policy(tmp_path):
    """``loss.entropy_coef_episodes`` on continuous actions: the TanhNormal's entropy (TorchRL's sampled
    estimate) weighted per inner episode, a finite loss, and a run that trains and evaluates."""
    cfg = load_config("varibad", QUICK + SMALL_POINT + ["loss.entropy_coef_episodes=[0.1,0.001]",
                                                       "collector.total_frames=320", f"output_dir={tmp_path}",
                                                       "plot=false"])
    out = run(cfg)
    assert out["history"][-1]["frames"] == 320
    assert all(math.isfinite(v) for v in out["losses"].values())
    assert out["losses"]["train/loss_entropy"] != 0.0


def test_continuous_varibad_policy_reads_the_encoders_belief_through_a_tanh_gaussian():
    cfg = load_config("varibad", SMALL_POINT)
    agent = make_agent(cfg, None, "cpu")
    env = make_env(cfg, 3, 2, 0, "cpu", agent)
    td = env.rollout(20, agent.policy, break_when_any_done=False)
    a = td["action"]
    assert a.shape == (3, 20, 2) and a.dtype == torch.float32
    assert bool((a.abs() < 1.0).all())  # inside the bounds of the action spec
    assert "belief_mean" in td.keys() and torch.isfinite(td["action_log_prob"]).all()
    # the belief changes along the trial (the encoder reads every transition)
    assert not torch.allclose(td["next", "belief_mean"][:, 0], td["next", "belief_mean"][:, -1])


def test_the_reference_gaussian_policy_draws_unbounded_actions_that_the_point_robot_clips():
    """``network.distribution=normal``: an unsquashed Gaussian (the variBAD reference's), whose log-probabilities
    are those of the actions drawn; the point robot moves by 0.1 x clip(a, -1, 1)."""
    cfg = load_config("varibad", SMALL_POINT + ["network.distribution=normal"])
    agent = make_agent(cfg, None, "cpu")
    with torch.no_grad():  # a wide Gaussian, so that draws leave [-1, 1]
        next(p for k, p in agent.actor.named_parameters() if k.endswith("log_std")).fill_(1.0)
    env = make_env(cfg, 3, 2, 0, "cpu", agent)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        td = env.rollout(20, agent.policy, break_when_any_done=False)
    a = td["action"]
    assert bool((a.abs() > 1.0).any())  # not squashed into the bounds
    loc, scale = td["loc"], td["scale"]
    expected = torch.distributions.Normal(loc, scale).log_prob(a).sum(-1)
    torch.testing.assert_close(td["action_log_prob"], expected)
    # the env's move is the clipped action's, within an inner episode (steps 0..8 of episode 1)
    move = td["next", "observation"][:, :9] - td["observation"][:, :9]
    torch.testing.assert_close(move, 0.1 * a[:, :9].clamp(-1.0, 1.0))
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        out = agent.policy(td[:, 0].clone())
    torch.testing.assert_close(out["action"], out["loc"])  # the deterministic action is the mean


@pytest.mark.parametrize("activation", ["relu", "tanh"])
def test_the_policys_input_embeddings_use_the_configured_activation(activation):
    """``network.embedding_activation``: the state and belief embeddings' nonlinearity (the reference: tanh)."""
    cfg = load_config("varibad", SMALL_POINT + [f"network.embedding_activation={activation}",
                                                "network.state_embedding=8", "network.latent_embedding=8"])
    concat = make_agent(cfg, None, "cpu").inputs.module
    kinds = [type(emb[1]) for emb in concat.embeddings]
    assert kinds == [{"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh}[activation]] * 2
    out = concat(torch.randn(5, 2), torch.randn(5, 5), torch.randn(5, 5))
    assert out.shape == (5, 16)
    assert bool((out >= 0).all()) if activation == "relu" else bool((out.abs() < 1).all() and (out < 0).any())


@pytest.mark.parametrize("env", ["cheetah_vel", "cheetah_dir", "walker_rand_params"])
@pytest.mark.parametrize("agent", ["varibad", "rl2", "average"])
def test_the_mujoco_families_take_the_references_normc_init_and_clipped_value_loss(env, agent):
    """The reference's cheetah-vel configurations (variBAD, RL², average) initialise the policy with normc
    and clip the value loss at PPO's clip parameter 0.1 (its walker configurations: 0.05, the average
    policy's 0.1): the built agent's hidden layers have rows of norm 5/3 (tanh's gain) and TorchRL's
    ClipPPOLoss gets ``clip_value`` equal to the clip parameter."""
    cfg = load_config("varibad", [f"env={env}", f"agent={agent}"])
    clip = 0.05 if env == "walker_rand_params" and agent != "average" else 0.1
    assert cfg.network.init == "normc" and cfg.loss.clip_value == clip == cfg.loss.clip_epsilon
    torch.manual_seed(0)
    built = make_agent(cfg, None, "cpu")
    assert built.ppo.clip_value == pytest.approx(clip)
    hidden = [m for m in built.ppo.actor_network.modules() if isinstance(m, torch.nn.Linear)
              and m.out_features == cfg.network.layers[0]]
    assert hidden
    for lin in hidden:
        torch.testing.assert_close(lin.weight.norm(dim=1), torch.full((lin.out_features,), 5 / 3))


@pytest.mark.parametrize("agent", ["varibad", "rl2", "average"])
def test_the_point_robot_weighs_the_value_loss_as_the_reference(agent):
    """The reference's PPO halves its Huber value loss before the coefficient 0.5, so its value loss weighs
    0.25; TorchRL's ClipPPOLoss applies ``critic_coeff`` alone: the point robot's agents get 0.25."""
    cfg = load_config("varibad", ["env=point_robot", f"agent={agent}"])
    assert cfg.loss.critic_coef == 0.25 and cfg.loss.loss_critic_type == "smooth_l1"
    built = make_agent(cfg, None, "cpu")
    assert float(built.ppo.critic_coeff) == pytest.approx(0.25)


def test_a_cheetah_vel_run_writes_its_curves_and_behaviour_pictures(tmp_path):
    out = run(load_config("varibad", QUICK + SMALL_CHEETAH + ["collector.total_frames=80",
                                                              f"output_dir={tmp_path}"]))
    for picture in ("curves.png", "behaviour.png"):
        assert (out["out_dir"] / picture).stat().st_size > 0
    assert [row["frames"] for row in out["history"]] == [40, 80, 80]  # two iterations, then the final one


@pytest.mark.parametrize("env", ["ant_goal", "walker_rand_params", "cheetah_dir"])
def test_other_mujoco_families_train_with_their_pictures(tmp_path, env):
    agent = "rl2" if env == "walker_rand_params" else "oracle"
    over = [o for o in SMALL_CHEETAH if not o.startswith("env=")] + ["loss.minibatches=2"]
    if env == "cheetah_dir":  # and the reference's unbounded Gaussian: MuJoCo clamps the controls it gets
        over.append("network.distribution=normal")
    cfg = load_config("varibad", QUICK + over + [f"env={env}", f"agent={agent}", "collector.total_frames=20",
                                                 f"output_dir={tmp_path}"])
    out = run(cfg)
    assert math.isfinite(out["history"][-1]["episode_1"])
    assert (out["out_dir"] / "behaviour.png").stat().st_size > 0


def test_the_reward_scaler_divides_by_the_std_of_discounted_returns():
    gamma = 0.5
    r = torch.tensor([[1.0, 2.0, 3.0, 4.0], [0.0, -1.0, 0.0, 1.0]]).unsqueeze(-1)
    done = torch.zeros(2, 4, 1, dtype=torch.bool)
    done[:, 1] = True  # a trial ends after step 1: the return restarts at step 2
    batch = TensorDict({("next", "reward"): r, ("next", "done"): done}, [2, 4])
    returns = torch.tensor([[1.0, 2.5, 3.0, 5.5], [0.0, -1.0, 0.0, 1.0]])
    scaler = RewardScaler(gamma)
    out = scaler(batch)
    count = 1e-4 + 8  # the prior pseudo-count 1e-4 with mean 0, variance 1
    mean = returns.mean().item() * 8 / count
    m, v = returns.mean().item(), returns.var(unbiased=False).item()
    var = (1e-4 * 1.0 + v * 8 + m ** 2 * 1e-4 * 8 / count) / count
    assert scaler.mean == pytest.approx(mean) and scaler.var == pytest.approx(var)
    assert torch.allclose(out["next", "reward"], r / math.sqrt(var + 1e-8))
    assert torch.equal(batch["next", "reward"], r)  # the batch itself (the VAE's copy) is untouched


def test_running_norm_matches_the_moments_of_all_batches_seen():
    torch.manual_seed(0)
    norm = RunningNorm(3)
    data = [torch.randn(50, 3) * torch.tensor([1.0, 5.0, 0.1]) + 2.0 for _ in range(4)]
    for x in data:
        norm.update(x)
    everything = torch.cat(data).double()
    assert torch.allclose(norm.mean.double(), everything.mean(0), atol=1e-4)
    assert torch.allclose(norm.var.double(), everything.var(0, unbiased=False), rtol=1e-3)
    y = norm(everything.float())
    assert torch.allclose(y.mean(0), torch.zeros(3), atol=1e-3)
    assert torch.allclose(y.std(0), torch.ones(3), atol=1e-2)
    concat = Concat({1: 4}, normalize=[3, 4])  # the one-hot part is never normalised
    concat.update(torch.ones(5, 3), torch.zeros(5, 1))
    assert torch.equal(concat(torch.ones(2, 3), torch.tensor([[1.0], [3.0]]))[:, 3:],
                       torch.tensor([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]))


def test_a_task_outside_the_support_is_refused_at_set_tasks():
    cfg = load_config("varibad", SMALL_CHEETAH)
    env = make_env(cfg, 2, 2, 0, "cpu")
    env.reset()
    with pytest.raises(ValueError, match="target velocity must be >= 0"):
        env.base_env.set_tasks(torch.tensor([[1.0], [-0.5]]))
    env.close()


def test_continuous_states_and_actions_are_refused_by_the_tabular_beliefs():
    from torchrl.envs import TransformedEnv

    from brl_envs import PointRobotEnv
    from brl_envs.domains import chain
    from brl_torchrl.beliefs import DirichletBelief

    with pytest.raises(ValueError, match="continuous .* cannot be counted"):
        TransformedEnv(PointRobotEnv(2), DirichletBelief()).reset()  # sizes from the specs: none to count
    with pytest.raises(ValueError, match="continuous .* cannot be counted"):
        TransformedEnv(PointRobotEnv(2), DirichletBelief.from_prior(chain(prior="tied"))).reset()


@pytest.mark.parametrize("agent", ["varibad", "rl2"])
def test_collection_in_two_worker_processes_trains_with_the_synced_weights(tmp_path, agent):
    """``collector.backend=multiprocess collector.workers=2``: each worker steps half of the sub-envs (variBAD's
    belief runs policy-side; that it equals the trainer's encoder's is tested in tests/test_scaling.py)."""
    over = QUICK + SMALL_POINT + [f"agent={agent}", "collector.backend=multiprocess", "collector.workers=2",
                                  "collector.total_frames=480", f"output_dir={tmp_path}", "plot=false",
                                  "loss.minibatches=2"]
    out = run(load_config("varibad", over))
    assert out["frames"] == 480 and out["history"][-1]["frames"] == 480
    for k, v in out["losses"].items():
        assert math.isfinite(v), (k, v)


def test_worker_collection_config_is_checked_at_start_up():
    from brl_recipes.schema import ConfigError
    from brl_recipes.varibad.utils import check_config

    with pytest.raises(ConfigError, match="collector.workers=2: backend=local collects in this process"):
        check_config(load_config("varibad", SMALL_POINT + ["collector.workers=2"]))
    with pytest.raises(ConfigError, match="collector.workers=3: it must divide env.num_envs=8"):
        check_config(load_config("varibad", SMALL_POINT + ["collector.workers=3",
                                                           "collector.backend=multiprocess"]))
    with pytest.raises(ConfigError, match="collector.backend='ray': must be one of local, multiprocess"):
        check_config(load_config("varibad", SMALL_POINT + ["collector.backend=ray"]))


def test_per_episode_returns_stop_at_the_end_of_a_trial_that_ends_early():
    """Hopper falls within a few steps under random actions, so its trial (2 episodes) ends before the
    rollout's k·H steps; the steps a rollout takes past the trial's end belong to no episode."""
    from brl_recipes.varibad.utils import per_episode_returns

    cfg = load_config("varibad", ["env=hopper_rand_params", "agent=rl2", "env.horizon=50", "env.episodes=2"])
    env = make_env(cfg, 6, 2, 0, "cpu")
    torch.manual_seed(0)
    td = env.rollout(100, auto_reset=False, tensordict=env.reset(), break_when_any_done=False)
    env.close()
    done = td["next", "done"].squeeze(-1)
    assert bool(done[:, :-1].any()), "no trial ended early: the test needs a falling robot"
    returns = per_episode_returns(td, 2)
    for i in range(6):
        end = int(done[i].nonzero()[0]) if bool(done[i].any()) else 99
        r, ep = td["next", "reward"][i, : end + 1, 0].double(), td["episode"][i, : end + 1]
        expected = [float(r[ep == e].sum()) for e in (0, 1)]
        assert returns[i].tolist() == pytest.approx(expected), i


def test_the_training_trial_return_counts_finished_trials_only():
    from brl_recipes.varibad.utils import mean_trial_return

    r = torch.tensor([[1.0, 1.0, 1.0, 1.0], [2.0, 2.0, 5.0, 7.0]]).unsqueeze(-1)
    done = torch.tensor([[False, False, False, True], [False, True, False, False]]).unsqueeze(-1)
    batch = TensorDict({("next", "reward"): r, ("next", "done"): done}, [2, 4])
    # row 0: one trial of 4 (return 4); row 1: a trial ended early (return 4), then an unfinished one
    assert mean_trial_return(batch) == pytest.approx(4.0)


@pytest.mark.parametrize("env, minibatches, varibad_minibatches",
                         [("point_robot", 8, 8), ("cheetah_vel", 4, 8), ("walker_rand_params", 4, 4)])
def test_rl2_takes_the_references_rl2_configuration_on_the_continuous_families(env, minibatches,
                                                                              varibad_minibatches):
    """The reference's RL² configurations (pointrobot, cheetah_vel) differ from its variBAD ones: the policy
    reads only ReLU of two 128-unit linear heads on the GRU's state (one Linear to 256, then ReLU), not the
    state, through one hidden layer of 128; 16 processes × 2 trials per update (here 32 sub-envs × 1 trial),
    split into 8 (point robot) or 4 (cheetah-vel) minibatches. variBAD keeps the family's own settings (its
    walker configuration: minibatches of 1 600 frames, 4 of 16 x 400)."""
    cfg = load_config("varibad", [f"env={env}", "agent=rl2"])
    assert list(cfg.network.layers) == [128] and cfg.env.num_envs == 32 and cfg.loss.minibatches == minibatches
    assert cfg.rl2.hidden_size == 128 and cfg.rl2.feature_layer == 256 and cfg.rl2.state_to_policy is False
    built = make_agent(cfg, None, "cpu")
    linears = [m for m in built.ppo.actor_network.modules() if isinstance(m, torch.nn.Linear)]
    # the embeddings of state, reward and action, the feature layer 128 -> 256, one hidden layer, the mean
    A = built.info.action_dim
    assert [(m.in_features, m.out_features) for m in linears[-3:]] == [(128, 256), (256, 128), (128, A)]
    td = TensorDict({"observation": torch.randn(3, built.info.obs_dim), "rl2_features": torch.randn(3, 128)}, [3])
    hyper = built.actor.module[0].module[2]  # embed, GRU, policy input, head
    out = hyper(td.clone())["hyper_state"]
    assert out.shape == (3, 256) and bool((out >= 0).all())  # ReLU features, no state appended
    base = load_config("varibad", [f"env={env}", "agent=varibad"])
    assert list(base.network.layers) != [128] and base.env.num_envs == 16
    assert base.loss.minibatches == varibad_minibatches
    # an override on the command line wins for RL² too
    over = load_config("varibad", [f"env={env}", "agent=rl2", "env.num_envs=8", "network.layers=[64,64]"])
    assert over.env.num_envs == 8 and list(over.network.layers) == [64, 64]


def test_rl2_can_still_feed_the_state_and_the_raw_gru_state_to_its_policy():
    cfg = load_config("varibad", SMALL_POINT + ["agent=rl2", "rl2.state_to_policy=true", "rl2.feature_layer=0"])
    built = make_agent(cfg, None, "cpu")
    hyper = built.actor.module[0].module[2]
    h, obs = torch.randn(3, 16), torch.randn(3, 2)
    out = hyper(TensorDict({"observation": obs, "rl2_features": h}, [3]))["hyper_state"]
    torch.testing.assert_close(out, torch.cat([h, obs], -1))


def test_the_behaviour_picture_reads_each_episodes_own_steps_when_a_robot_falls(monkeypatch):
    """Hopper falls within a few steps under an untrained policy: its trial ends before k·H steps, and the
    picture's per-episode returns are those of the trial's episodes (``per_episode_returns``), not sums over
    fixed blocks of H steps that run into the next trial."""
    import matplotlib

    matplotlib.use("Agg")
    from brl_recipes.varibad import visualise
    from brl_recipes.varibad.utils import env_info, make_prior, per_episode_returns

    cfg = load_config("varibad", ["env=hopper_rand_params", "agent=oracle", "env.horizon=40", "env.episodes=2",
                                  "env.num_envs=2", "network.layers=[8]", "logger.backend=none",
                                  "eval.exploration=random"])
    torch.manual_seed(0)
    agent = make_agent(cfg, make_prior(cfg), "cpu", env_info(cfg))
    seen = {}

    def keep(*args, **kwargs):
        seen["td"] = td = rollout(*args, **kwargs)
        return td

    rollout = visualise.rollout_trial
    monkeypatch.setattr(visualise, "rollout_trial", keep)
    fig = visualise.task_figure(agent, cfg, seed=1, tasks_shown=4)
    td = seen["td"]
    assert bool(td["next", "done"][:, :-1].any())  # some trial ended early: the case in question
    shown = [[float(t.get_text().split("return ")[1]) for t in ax.get_legend().get_texts()
              if "return" in t.get_text()] for ax in fig.axes]
    expected = per_episode_returns(td, 2)
    for i, row in enumerate(shown):
        assert row == pytest.approx([round(float(x), 1) for x in expected[i]][:len(row)], abs=0.051)


def test_network_options_an_agent_does_not_read_are_refused():
    """RL²'s policy reads the GRU's features (its inputs are embedded by rl2.*), and the average policy has
    no belief or task input: a network option they would ignore is refused, naming it; every env family's
    defaults pass for every agent."""
    from brl_recipes.schema import ConfigError
    from brl_recipes.varibad.utils import check_config

    for key, value in (("state_embedding", 16), ("latent_embedding", 16), ("normalize_inputs", "true"),
                       ("embedding_activation", "tanh")):
        with pytest.raises(ConfigError, match=rf"network.{key}=.*agent=rl2 does not read it"):
            check_config(load_config("rl2", [f"network.{key}={value}"]))
    with pytest.raises(ConfigError, match=r"network.latent_embedding=16: agent=average does not read it"):
        check_config(load_config("varibad", ["agent=average", "network.latent_embedding=16"]))
    check_config(load_config("varibad", ["agent=oracle", "network.latent_embedding=16"]))  # the task's embedding
    for env in ("point_robot", "cheetah_vel", "ant_goal", "gridworld"):
        for agent in ("varibad", "rl2", "oracle", "average"):
            check_config(load_config("varibad", [f"env={env}", f"agent={agent}"]))


# ------------------------------------------------------------ variBAD on the families whose robot falls
SMALL_HOPPER = [o for o in SMALL_CHEETAH if not o.startswith("env=")] + [
    "env=hopper_rand_params", "env.horizon=20", "env.num_envs=4", "loss.minibatches=2", "vae.tbptt=null"]


def test_the_vae_trains_on_each_rows_first_trial_when_a_robot_falls():
    """A batch row of a family whose robot falls holds its first trial (k·H steps or fewer), then the start of
    the next; the VAE's trials are the rows masked to the first (the later complete trials of a row are the
    short ones, which the first trial alone does not over-sample)."""
    from brl_recipes.varibad.utils import in_first_trial, trials_of

    r = torch.zeros(2, 5, 1)
    done = torch.tensor([[False, True, False, False, True], [False, False, False, False, True]]).unsqueeze(-1)
    td = TensorDict({"observation": torch.zeros(2, 5, 3), "action": torch.zeros(2, 5, 1),
                     "task": torch.zeros(2, 5, 1), ("next", "reward"): r, ("next", "done"): done,
                     ("next", "final_observation"): torch.zeros(2, 5, 3)}, [2, 5])
    trials = trials_of(td, first_trial_only=True)
    assert trials["collector", "mask"].tolist() == [[True, True, False, False, False], [True] * 5]
    assert torch.equal(trials["collector", "mask"], in_first_trial(td))
    assert "mask" not in trials_of(td).get("collector", TensorDict()).keys()  # fixed-length trials: none


def test_varibad_trains_and_evaluates_on_a_robot_that_falls(tmp_path):
    """Hopper with random physics falls within a few steps under a fresh policy, so its trials end early:
    variBAD now runs on it with the reference's walker settings (a state decoder, no reward decoder)."""
    from brl_recipes.varibad.utils import trials_of
    from brl_recipes.varibad.varibad import build, make_collector

    cfg = load_config("varibad", QUICK + SMALL_HOPPER + ["collector.total_frames=320", f"output_dir={tmp_path}"])
    setup = build(cfg)
    collector = make_collector(setup, 1)
    batch = next(iter(collector))
    collector.shutdown()
    mask = trials_of(batch, first_trial_only=True)["collector", "mask"]
    assert not bool(mask.all()), "no trial ended early: the test needs a falling robot"
    assert setup.agent.vae_loss(trials_of(batch, first_trial_only=True))["loss_state"] > 0
    out = run(cfg)
    assert {"vae/loss_state", "vae/loss_kl"} <= set(out["losses"]) and "vae/loss_reward" not in out["losses"]
    for k, v in out["losses"].items():
        assert math.isfinite(v), (k, v)
    assert math.isfinite(out["history"][-1]["episode_1"])
    assert (out["out_dir"] / "behaviour.png").stat().st_size > 0


@pytest.mark.parametrize("env", ["walker_rand_params", "hopper_rand_params"])
def test_the_random_physics_families_take_the_references_walker_vae(env):
    """The reference's walker variBAD: states decoded (256-128), no reward decoder, latent 10, KL weight 1,
    embeddings of 32, PPO clip 0.05 and minibatches of 1 600 frames (4 of a 16 x 400 batch)."""
    checked = __import__("brl_recipes.varibad.utils", fromlist=["check_config"]).check_config(
        load_config("varibad", [f"env={env}"]))
    v, loss = checked["vae"], checked["loss"]
    assert (v["decode_state"], v["decode_reward"], v["state_decoder_layers"]) == (True, False, [256, 128])
    assert (v["latent_dim"], v["kl_weight"], v["action_embedding"], v["reward_embedding"]) == (10, 1.0, 32, 32)
    assert (loss["clip_epsilon"], loss["minibatches"]) == (0.05, 4)
    built = make_agent(load_config("varibad", [f"env={env}"]), None, "cpu")
    assert built.vae_loss.reward_decoder is None
    assert [m.out_features for m in built.vae_loss.state_decoder.modules()
            if isinstance(m, torch.nn.Linear)][:2] == [256, 128]
