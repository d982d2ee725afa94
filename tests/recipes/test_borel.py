"""The BOReL recipe: its collection agents, the resumable collection, the stage files and its refusals."""
from __future__ import annotations

import json
import shutil

import pytest
import torch
from torch import nn
from torchrl.envs.utils import check_env_specs

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import varibad_gridworld
from brl_recipes.borel import borel
from brl_recipes.borel.agents import PerTaskBuffer, TaskEnsembleMLP
from brl_recipes.cli import load_config, main
from brl_torchrl.data import load_dataset

TINY = ["collect.trials_per_task=4", "collect.initial_trials=2", "collect.trials_per_iteration=1",
        "collect.updates_per_iteration=3", "collect.batch_size=16", "collect.write_every=1",
        "collect.eps_trials=2",
        "vae.updates=3", "vae.batch_trials=8", "train.updates=4", "train.eval_interval=2",
        "train.transitions_per_task=8", "logger.backend=none", "progress=false", "plot=false"]


def test_uniform_starts_cover_every_cell_and_pass_the_spec_checks():
    env = TabularBAMDPEnv(varibad_gridworld(), num_envs=64, episodes_per_trial=2, horizon=3, tasks="prior",
                          observation_mode="coords", start="uniform", seed=0)
    check_env_specs(env)
    td = env.rollout(6, auto_reset=True, break_when_any_done=False)
    # starts: the reset state and the in-step reset after episode 1 (step 3's next observation)
    starts = torch.cat([td["observation"][:, 0], td["next", "observation"][:, 2]])
    cells = {tuple(c) for c in starts.long().tolist()}
    assert len(cells) >= 20  # 128 uniform draws over 25 cells: (24/25)^128 ~ 0.5% per cell to be missed
    fixed = TabularBAMDPEnv(varibad_gridworld(), num_envs=8, tasks="prior", observation_mode="coords", seed=0)
    assert (fixed.reset()["observation"] == 0).all()
    with pytest.raises(ValueError, match="start must be one of"):
        TabularBAMDPEnv(varibad_gridworld(), start="random")


def test_the_ensemble_is_independent_mlps_and_both_paths_agree():
    torch.manual_seed(0)
    net = TaskEnsembleMLP(3, in_dim=2, out_dim=4, layers=[5])
    x = torch.randn(3, 7, 2)
    slot = torch.arange(3).unsqueeze(-1).expand(3, 7)
    stratified = net(x, slot)  # the batched-matmul path
    assert torch.equal(net(x.reshape(21, 2), slot.reshape(21)).reshape(3, 7, 4), stratified)  # flat, task-major
    perm = torch.randperm(21)
    mixed = net(x.reshape(21, 2)[perm], slot.reshape(21)[perm])  # the gathered path (rows in any order)
    torch.testing.assert_close(stratified.reshape(21, 4)[perm], mixed)
    for k in range(3):  # member k is the MLP with its own weights
        ref = nn.Sequential(nn.Linear(2, 5), nn.ReLU(), nn.Linear(5, 4))
        ref[0].weight.data, ref[0].bias.data = net.weights[0][k].T, net.biases[0][k]
        ref[2].weight.data, ref[2].bias.data = net.weights[1][k].T, net.biases[1][k]
        torch.testing.assert_close(stratified[k], ref(x[k]))
    stratified[0].sum().backward()  # only member 0's weights get gradients from member 0's rows
    assert net.weights[0].grad[1:].abs().sum() == 0 and net.weights[0].grad[0].abs().sum() > 0


def test_a_per_task_buffer_samples_each_task_from_its_own_transitions():
    from tensordict import TensorDict

    buf = PerTaskBuffer(3, capacity=10)
    buf.extend(TensorDict({"task_id": torch.arange(3).unsqueeze(-1).expand(3, 4).clone()}, [3, 4]))
    sample = buf.sample(50)
    assert sample.batch_size == (3, 50)
    assert (sample["task_id"] == torch.arange(3).unsqueeze(-1)).all()
    with pytest.raises(ValueError, match="exceed the capacity"):
        buf.extend(TensorDict({"task_id": torch.zeros(3, 7, dtype=torch.long)}, [3, 7]))


def test_q_targets_stop_at_the_goal_or_at_the_trial_end():
    from tensordict import TensorDict

    from brl_recipes.borel.agents import mark_terminal

    batch = TensorDict({"next": {"reward": torch.tensor([[-0.1], [1.0], [-0.1]]),
                                 "done": torch.tensor([[False], [False], [True]])}}, [3])
    assert mark_terminal(batch.clone(), "goal")["next", "terminated"].squeeze(-1).tolist() == [False, True, False]
    assert mark_terminal(batch.clone(), "trial_end")["next", "terminated"].squeeze(-1).tolist() == [False, False,
                                                                                                     True]
    with pytest.raises(ValueError, match="terminal must be one of"):
        mark_terminal(batch, "never")


def _data(path):
    ds = load_dataset(path)
    return ds, ds.data.to_tensordict()


def _killed_and_resumed(tmp_path, monkeypatch, base, kill_at):
    """Collect ``whole`` uninterrupted; collect ``cut``, killed after ``kill_at`` commits, then resumed.
    Returns both datasets and their trials."""
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    borel.run(load_config("borel", [*base, f"collect.path={whole}", f"output_dir={tmp_path / 'r1'}"]))
    calls = {"n": 0}
    real = borel.save_checkpoint

    def dies(path, state):
        real(path, state)
        calls["n"] += 1
        if calls["n"] == kill_at:
            raise KeyboardInterrupt("killed")

    monkeypatch.setattr(borel, "save_checkpoint", dies)
    with pytest.raises(KeyboardInterrupt):
        borel.run(load_config("borel", [*base, f"collect.path={cut}", f"output_dir={tmp_path / 'r2'}"]))
    assert not cut.exists() and (tmp_path / "cut.partial").is_dir()
    monkeypatch.setattr(borel, "save_checkpoint", real)
    borel.run(load_config("borel", [*base, f"collect.path={cut}", f"output_dir={tmp_path / 'r3'}"]))
    assert not (tmp_path / "cut.collect-state.pt").exists()
    return (*_data(whole), *_data(cut))


def test_a_killed_collection_resumes_to_exactly_the_uninterrupted_dataset(tmp_path, monkeypatch):
    a, ta, b, tb = _killed_and_resumed(tmp_path, monkeypatch, ["stage=collect", *TINY], kill_at=2)
    assert a.num_trials == b.num_trials == 21 * 4
    assert a.manifest["tasks"] == b.manifest["tasks"]
    assert (ta == tb).all()
    # each task's trials are that task's: the goal recorded is the env's
    assert (ta["next", "task"] == ta["task"]).all()
    # the random starts: episode starts are spread over the grid
    assert len({tuple(c) for c in ta["observation"][:, 0].long().tolist()}) > 5


def test_all_stages_run_and_each_stage_reads_the_previous_ones_output(tmp_path):
    out = borel.run(load_config("borel", [*TINY, f"output_dir={tmp_path / 'all'}"]))
    run_dir = out["out_dir"]
    for name in ("dataset", "vae", "hyper_dataset", "policy"):
        assert (run_dir / name / "manifest.json").is_file()
    assert len(out["final"]["returns"]) == 6
    assert out["final"]["references"]["bayes_optimal"][:2] == pytest.approx([4.0, 11.071], abs=1e-3)
    rows = (run_dir / "eval.csv").read_text().splitlines()
    assert rows[0].startswith("agent,episode_1") and rows[1].startswith("borel,")
    # eval alone, from the policy folder: the same numbers
    again = borel.run(load_config("borel", [*TINY, "stage=eval", f"inputs.policy={run_dir / 'policy'}",
                                            f"output_dir={tmp_path / 'eval'}"]))
    assert again["final"]["returns"] == out["final"]["returns"]
    # evaluating on another trial structure than the policy was trained on: refused, not run
    with pytest.raises(ValueError, match=r"field env\.horizon is 15, expected 20"):
        borel.run(load_config("borel", [*TINY, "stage=eval", f"inputs.policy={run_dir / 'policy'}",
                                        "env.horizon=20", f"output_dir={tmp_path / 'e1'}"]))
    # a damaged weights file, a changed source: refused with the file named
    shutil.copytree(run_dir, tmp_path / "copy")
    (tmp_path / "copy" / "policy" / "weights.pt").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="policy weights .*weights.pt.*sha256 differs"):
        borel.run(load_config("borel", [*TINY, "stage=eval", f"inputs.policy={tmp_path / 'copy' / 'policy'}",
                                        f"output_dir={tmp_path / 'e2'}"]))
    manifest = run_dir / "hyper_dataset" / "manifest.json"
    m = json.loads(manifest.read_text())
    m["created"] = "changed"
    manifest.write_text(json.dumps(m))
    with pytest.raises(ValueError, match="field sources.hyper_dataset .* has changed since this stage was made"):
        borel.run(load_config("borel", [*TINY, "stage=eval", f"inputs.policy={run_dir / 'policy'}",
                                        f"output_dir={tmp_path / 'e3'}"]))


def test_the_conservative_loss_option_trains_on_the_same_hyper_states(tmp_path):
    out = borel.run(load_config("borel", [*TINY, "train.loss=cql", "train.cql_weight=2.0",
                                          f"output_dir={tmp_path}"]))
    manifest, _ = borel.read_stage(out["out_dir"] / "policy", "policy")
    assert manifest["config"]["loss"] == "cql" and manifest["config"]["cql_weight"] == 2.0
    assert len(out["final"]["returns"]) == 6


def test_reward_relabelled_copies_join_the_offline_rl_data(tmp_path):
    """``relabel.policy_copies=2``: the hyper-state dataset holds each task's trials and two relabelled
    copies (manifest records them); ``relabel.enabled=false`` (the no-relabelling ablation) makes none."""
    out = borel.run(load_config("borel", [*TINY, "relabel.policy_copies=2", f"output_dir={tmp_path / 'rr'}"]))
    hyper = load_dataset(out["out_dir"] / "hyper_dataset")
    data = load_dataset(out["out_dir"] / "dataset")
    assert hyper.num_trials == 3 * data.num_trials
    rec = hyper.manifest["agent"]["state_relabelling"]["reward_relabelling"]
    assert rec["copies"] == 2 and rec["keep_original"] is True and rec["episodes"] == 2
    assert len(out["final"]["returns"]) == 6
    none = borel.run(load_config("borel", [*TINY, "relabel.policy_copies=2", "relabel.enabled=false",
                                           f"inputs.dataset={out['out_dir'] / 'dataset'}",
                                           f"output_dir={tmp_path / 'none'}"]))
    plain = load_dataset(none["out_dir"] / "hyper_dataset")
    assert plain.num_trials == data.num_trials
    assert "reward_relabelling" not in plain.manifest["agent"]["state_relabelling"]


def test_a_dataset_of_another_env_is_refused_before_training(tmp_path):
    out = borel.run(load_config("borel", [*TINY, "stage=collect", f"output_dir={tmp_path / 'c'}"]))
    with pytest.raises(ValueError, match="horizon"):
        borel.run(load_config("borel", [*TINY, "stage=vae", "env.horizon=10", f"inputs.dataset={out['dataset']}",
                                        f"output_dir={tmp_path / 'v'}"]))


@pytest.mark.parametrize(("overrides", "message"), [
    (["stage=vae"], "stage=vae reads the previous stage's output: set inputs.dataset=PATH"),
    (["stage=eval"], "stage=eval reads the previous stage's output: set inputs.policy=PATH"),
    (["inputs.dataset=/no/such/dataset", "stage=vae"], "inputs.dataset='/no/such/dataset': no such directory"),
    (["relabel.episodes=4"], "relabel.episodes=4: it must be below env.episodes=4"),
    (["collect.initial_trials=600"], "collect.initial_trials=600: it must not exceed collect.trials_per_task=510"),
    (["stage=fit"], "stage='fit': must be one of collect, vae, relabel, train, eval, all"),
    (["env.name=mars"], "env.name='mars': must be one of gridworld, point_robot"),
    (["train.loss=sac"], "train.loss='sac': env.name=gridworld takes dqn or cql (discrete actions)"),
    (["env=point_robot", "train.loss=dqn"],
     "train.loss='dqn': env.name=point_robot takes sac (continuous actions)"),
    (["env=point_robot", "env.train_tasks=4"],
     "train.tasks_per_batch=16: larger than the 4 training goals (env.train_tasks) the dataset holds"),
    (["env.size=3"], "train.tasks_per_batch=16: larger than the 5 goal cells of the gridworld"),
    (["+train.lr_=1"], "unknown key 'train.lr_' (did you mean 'train.lr'?)"),
    (["train.terminal=never"], "train.terminal='never': must be one of goal, trial_end"),
    (["vae.state_input=index"], "vae.state_input='index': must be one of coords, cell"),
    (["env=point_robot", "vae.state_input=cell"],
     "vae.state_input=cell: a one-hot of the cell needs the gridworld's cells (env.name=point_robot)"),
])
def test_bad_borel_config_is_refused_before_anything_is_written(tmp_path, capsys, overrides, message):
    out = tmp_path / "out"
    assert main(["run", "borel", *overrides, f"output_dir={out}"]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert not out.exists()


def test_an_existing_collect_path_is_refused(tmp_path, capsys):
    (tmp_path / "ds").mkdir()
    assert main(["run", "borel", f"collect.path={tmp_path / 'ds'}", f"output_dir={tmp_path / 'out'}"]) == 2
    assert "a dataset exists there already" in capsys.readouterr().err


def test_goal_belief_error_is_the_total_variation_to_the_exact_posterior():
    """A decoder whose heads are all equal gives ``q = 1/25`` on every cell, so its distance to a posterior
    uniform over ``n`` candidate cells is ``1 − n/25``; heads proportional to the exact posterior give 0."""
    from brl_recipes.borel.tasks import goal_belief_error
    from brl_torchrl.beliefs import GoalPosterior

    class Heads(nn.Module):  # the decoder's probabilities are the "posterior mean" itself
        def probabilities(self, latent):
            return latent

    prior = varibad_gridworld()
    env = TabularBAMDPEnv(prior, num_envs=6, episodes_per_trial=4, horizon=15, tasks="prior",
                          observation_mode="coords", seed=3)
    torch.manual_seed(3)
    trials = env.rollout(60, break_when_any_done=False)
    exact = GoalPosterior(prior, observation_mode="coords")(trials.clone())["next", "goal_posterior"]
    n = (exact > 0).sum(-1).double()
    assert n.min() < n.max()  # some candidates ruled out, some goals found: the values vary
    trials["next", "belief_mean"] = torch.ones(6, 60, 25)
    torch.testing.assert_close(goal_belief_error(Heads(), prior, trials).double(), (1 - n / 25).mean(0),
                               atol=1e-6, rtol=0)
    trials["next", "belief_mean"] = 0.5 * exact
    torch.testing.assert_close(goal_belief_error(Heads(), prior, trials), torch.zeros(60), atol=1e-6, rtol=0)


@pytest.mark.parametrize("env", ["gridworld", "point_robot"])
def test_the_task_decoder_is_trained_on_the_trials_own_task_at_every_posterior(env):
    """``vae.decode_task``: variBAD's task decoder beside the reward decoder. Its term sums, over a trial's
    ``T + 1`` posteriors, ``−log p(goal | m_t)`` (gridworld: a categorical over the 25 cells) or
    ``‖ĝ(m_t) − goal‖²`` (point robot), averaged over trials; with a constant output layer it is known by
    hand whatever latents the encoder draws."""
    from brl_recipes.borel.tasks import build_vae, make_base_env

    cfg = load_config("borel", [f"env={env}", "vae.decode_task=true"])
    vae = build_vae(cfg, cfg.vae)
    assert load_config("borel", [f"env={env}"]).vae.decode_task is False  # off by default
    assert build_vae(cfg, load_config("borel", [f"env={env}"]).vae).task_decoder is None
    base = make_base_env(cfg, 6, cfg.env.episodes, 5)
    T = cfg.env.horizon * cfg.env.episodes
    torch.manual_seed(5)
    trials = base.rollout(T, break_when_any_done=False)
    trials["task"] = trials["next", "task"]
    out_layer = vae.task_decoder.net[-1]
    with torch.no_grad():
        out_layer.weight.zero_()
        if env == "gridworld":  # logit 30 on the first trial's goal cell c, 0 elsewhere
            goal = trials["task"][:, 0, 0].long()
            c = int(goal[0])
            assert (goal != c).any()
            out_layer.bias.zero_()
            out_layer.bias[c] = 30.0
            lse = torch.logsumexp(out_layer.bias.double(), 0)
            ce = torch.where(goal == c, lse - 30.0, lse)
        else:  # the prediction (0.3, 0.4) for every posterior
            out_layer.bias.copy_(torch.tensor([0.3, 0.4]))
            ce = (trials["task"][:, 0].double() - torch.tensor([0.3, 0.4], dtype=torch.float64)).pow(2).sum(-1)
    loss = vae(trials)["loss_task"]
    torch.testing.assert_close(loss.double(), (T + 1) * ce.mean(), rtol=1e-5, atol=1e-4)
    fresh = build_vae(cfg, cfg.vae)  # as built, the term trains the encoder too: the latents carry the task
    fresh(trials)["loss_task"].backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in fresh.encoder.parameters())


def test_a_vae_stage_with_the_task_decoder_saves_and_reloads_it(tmp_path):
    out = borel.run(load_config("borel", [*TINY, "vae.decode_task=true", "stage=all", f"output_dir={tmp_path}"]))
    manifest, vae = borel.load_vae(load_config("borel", TINY), out["out_dir"] / "vae")
    assert manifest["config"]["decode_task"] is True and vae.task_decoder is not None
    _, weights = borel.read_stage(out["out_dir"] / "vae", "vae")
    assert any(k.startswith("task_decoder.") for k in weights["vae"])


def test_a_vae_stage_with_the_cell_input_saves_reloads_and_relabels_with_it(tmp_path):
    """``vae.state_input=cell``: the encoder embeds the cell's one-hot; the stage records the choice, the
    reloaded VAE has it, and the state-relabelled dataset's beliefs are that encoder's on the trials."""
    from brl_torchrl.modules import GridCellOneHot

    out = borel.run(load_config("borel", [*TINY, "vae.state_input=cell", "stage=all", f"output_dir={tmp_path}"]))
    manifest, vae = borel.load_vae(load_config("borel", TINY), out["out_dir"] / "vae")
    assert manifest["config"]["state_input"] == "cell"
    assert isinstance(vae.encoder.state_features, GridCellOneHot) and vae.encoder.embed_state[0].in_features == 25
    assert load_config("borel", TINY).vae.state_input == "coords"  # off by default
    data = load_dataset(out["dataset"]).data.to_tensordict()
    h = load_dataset(out["hyper_dataset"]).data.to_tensordict()
    with torch.no_grad():
        hidden = vae.encoder(data["action"], data["next", "reward"], data["next", "final_observation"])
        mean, logvar = vae.encoder.posterior(hidden[:, :-1])
    torch.testing.assert_close(h["hyper_state"], torch.cat([data["observation"], mean, logvar], -1))
    assert len(out["final"]["returns"]) == 4 + 2


@pytest.mark.parametrize("vae_updates, kl_weight, decode_task", [(0, None, False), (2, 1.0, True)])
def test_online_borel_trains_from_its_buffer_and_writes_its_curves(tmp_path, monkeypatch, vae_updates, kl_weight,
                                                                   decode_task):
    from brl_recipes.borel import online as online_mod

    built = []
    build = online_mod.build_vae
    monkeypatch.setattr(online_mod, "build_vae", lambda cfg, v: built.append(build(cfg, v)) or built[-1])
    overrides = ["stage=online", "online.frames=3840", "online.num_envs=16", "online.initial_trials=16",
                 f"online.vae_updates={vae_updates}", "online.rl_updates=2", "online.rl_batch_trials=4",
                 "online.eval_interval=2", "vae.batch_trials=8", "logger.backend=none", "progress=false",
                 "plot=false", f"output_dir={tmp_path}", f"vae.decode_task={decode_task}",
                 *([f"online.kl_weight={kl_weight}"] if kl_weight else [])]
    out = borel.run(load_config("borel", overrides))
    # online.kl_weight: the online VAE's own KL weight; unset, the vae group's (0.05)
    assert built[0].kl_weight == (kl_weight or 0.05)
    history = out["online"]["history"]
    assert [h["frames"] for h in history] == [1920, 3840]  # 16 trials of 60 steps per iteration
    assert all(0 <= h["belief_error"] <= 1 for h in history)  # the VAE's belief against the exact one
    # with the task decoder, its p(goal | m) against the exact posterior too
    assert all(("belief_error_task" in h) == decode_task for h in history)
    assert all(0 <= h.get("belief_error_task", 0) <= 1 for h in history)
    assert (built[0].task_decoder is not None) == decode_task
    assert all(len([k for k in h if k.startswith("episode_")]) == 6 for h in history)
    manifest, weights = borel.read_stage(out["out_dir"] / "online", "online")
    assert set(weights) == {"vae", "actor"} and manifest["history"] == history
    assert manifest["vae_config"]["kl_weight"] == (kl_weight or 0.05)
    assert (out["out_dir"] / "online_eval.csv").read_text().startswith("iteration,frames,wall_s,episode_1")



@pytest.mark.parametrize("reward", ["belief_exact", "belief_vae"])
def test_online_borel_trains_the_dqn_on_the_belief_reward(tmp_path, monkeypatch, reward):
    """``online.reward=belief_*``: every DQN batch's reward is R⁺ (the exact value: recomputed from the
    batch's own trials with the exact posterior), and the goal terminal still comes from the collected
    rewards."""
    from brl_recipes.borel import online as online_mod
    from brl_recipes.borel.agents import OfflineAgent
    from brl_torchrl.beliefs import GoalPosterior
    from brl_torchrl.data import BeliefReward

    seen = []
    update = OfflineAgent.update

    def spy(self, batch):
        seen.append(batch.clone())
        return update(self, batch)

    monkeypatch.setattr(OfflineAgent, "update", spy)
    made = []
    make = online_mod.make_belief_reward
    monkeypatch.setattr(online_mod, "make_belief_reward", lambda cfg, vae: made.append(make(cfg, vae)) or made[-1])
    overrides = ["stage=online", "online.frames=2880", "online.num_envs=16", "online.initial_trials=16",
                 "online.vae_updates=1", "online.rl_updates=2", "online.rl_batch_trials=4",
                 "online.eval_interval=3", f"online.reward={reward}", "online.belief_samples=3",
                 "vae.batch_trials=8", "logger.backend=none", "progress=false", "plot=false",
                 f"output_dir={tmp_path}"]
    borel.run(load_config("borel", overrides))
    assert len(seen) == 4 and isinstance(made[0], BeliefReward)
    assert made[0].normalise == (reward == "belief_vae")  # the gridworld's heads: one goal distribution
    exact = BeliefReward(GoalPosterior(varibad_gridworld()))
    for batch in seen:
        trials = batch.reshape(4, 60)
        # the collected reward, from the goal terminal (train.terminal=goal: where it paid the goal reward)
        env_reward = torch.where(trials["next", "terminated"], 1.0, -0.1)
        if reward == "belief_exact":
            redo = trials.clone()
            redo["next", "reward"] = env_reward
            torch.testing.assert_close(trials["next", "reward"], exact(redo)["next", "belief_reward"])
        else:  # the decoder's: between the two rewards, and not the collected ones
            r = trials["next", "reward"]
            assert ((r >= -0.1 - 1e-6) & (r <= 1.0 + 1e-6)).all() and not torch.equal(r, env_reward)


def _spy_online_dqn(monkeypatch, check_evaluate):
    """Record online BOReL's DQN batches (``seen``) and the hyper-states its evaluations' Q-network sees
    (``evaluated``); every evaluation call must pass ``check_evaluate(encoder, kwargs)``."""
    from brl_recipes.borel import online as online_mod
    from brl_recipes.borel.agents import HYPER_STATE, OfflineAgent

    seen, evaluated = [], []
    update = OfflineAgent.update
    monkeypatch.setattr(OfflineAgent, "update",
                        lambda self, batch: seen.append(batch.clone()) or update(self, batch))
    evaluate = online_mod.evaluate

    def spy_evaluate(cfg, actor, encoder, episodes, seed, **kwargs):
        assert check_evaluate(encoder, kwargs)
        record = actor.register_forward_pre_hook(lambda m, args: evaluated.append(args[0][HYPER_STATE].clone()))
        try:
            return evaluate(cfg, actor, encoder, episodes, seed, **kwargs)
        finally:
            record.remove()

    monkeypatch.setattr(online_mod, "evaluate", spy_evaluate)
    return seen, evaluated


def test_online_borel_on_the_exact_belief_acts_and_learns_on_exact_hyper_states(tmp_path, monkeypatch):
    """``online.belief=exact``: no VAE; every DQN batch's hyper-state is ``(s, b_t)`` before the step and
    ``(s', b_{t+1})`` after it, with ``b`` the exact goal posterior of the batch's own trials (recomputed
    here with Bayes' rule), and the evaluation's Q-network sees exact posteriors, the prior first."""
    from brl_recipes.borel.agents import HYPER_STATE
    from brl_torchrl.beliefs import GoalPosterior

    seen, evaluated = _spy_online_dqn(monkeypatch, lambda encoder, kwargs: encoder is None)
    overrides = ["stage=online", "online.belief=exact", "online.reward=belief_exact", "online.frames=2880",
                 "online.num_envs=16", "online.initial_trials=16", "online.rl_updates=2",
                 "online.rl_batch_trials=4", "online.eval_interval=3", "logger.backend=none", "progress=false",
                 "plot=false",
                 f"output_dir={tmp_path}"]
    out = borel.run(load_config("borel", overrides))
    assert len(seen) == 4 and len(out["online"]["history"]) == 1
    exact = GoalPosterior(varibad_gridworld())
    for batch in seen:
        trials = batch.reshape(4, 60).clone()
        trials["next", "reward"] = torch.where(trials["next", "terminated"], 1.0, -0.1)  # the collected reward
        exact(trials)
        before = torch.cat([trials["observation"], trials["goal_posterior"]], -1)
        torch.testing.assert_close(trials[HYPER_STATE], before)
        after = torch.cat([trials["next", "observation"], trials["next", "goal_posterior"]], -1)
        torch.testing.assert_close(trials["next", HYPER_STATE], after)
    # evaluation: one row per goal and step, a distribution over the 25 cells, the uniform prior first
    assert len(evaluated) == 6 * 15 and all(x.shape == (21, 27) for x in evaluated)
    beliefs = torch.stack(evaluated)[..., 2:]
    torch.testing.assert_close(beliefs.sum(-1), torch.ones(90, 21))
    first = beliefs[0]
    assert ((first > 0).sum(-1) == 21).all() and torch.allclose(first.max(-1).values, torch.tensor(1 / 21))
    _, weights = borel.read_stage(out["out_dir"] / "online", "online")
    assert set(weights) == {"actor"}  # no VAE built


def test_online_borel_on_the_decoded_belief_learns_on_the_decoders_goal_distribution(tmp_path, monkeypatch):
    """``online.belief=decoded``: the DQN's hyper-state is ``(s, q)``, ``q(c) ∝ p(r = 1 | μ, c)`` the reward
    decoder's heads at the encoder's posterior mean over the batch's own trial (recomputed here with the
    same VAE, kept fixed by ``online.vae_updates=0``), before and after each step; the evaluation's
    Q-network sees goal distributions over the 25 cells."""
    from brl_recipes.borel import online as online_mod
    from brl_recipes.borel.agents import HYPER_STATE
    from brl_torchrl.data import StateRelabel

    built = []
    build = online_mod.build_vae
    monkeypatch.setattr(online_mod, "build_vae", lambda cfg, v: built.append(build(cfg, v)) or built[-1])
    seen, evaluated = _spy_online_dqn(monkeypatch,
                                      lambda encoder, kwargs: kwargs["belief_decoder"] is built[0].reward_decoder)
    # an evaluation after every iteration, the first before any update: the updates after it still decode
    overrides = ["stage=online", "online.belief=decoded", "online.frames=2880", "online.num_envs=16",
                 "online.initial_trials=16", "online.vae_updates=0", "online.rl_updates=2",
                 "online.rl_batch_trials=4", "online.eval_interval=1", "logger.backend=none", "progress=false",
                 "plot=false", f"output_dir={tmp_path}"]
    out = borel.run(load_config("borel", overrides))
    assert len(seen) == 4 and len(out["online"]["history"]) == 3
    vae = built[0]
    for batch in seen:
        trials = StateRelabel(vae.encoder)(batch.reshape(4, 60).clone())
        for part, obs in ((trials, trials["observation"]), (trials["next"], trials["next", "observation"])):
            heads = vae.reward_decoder.probabilities(part["belief_mean"])
            q = heads / heads.sum(-1, keepdim=True)
            torch.testing.assert_close(part[HYPER_STATE], torch.cat([obs, q], -1))
    assert len(evaluated) == 3 * 6 * 15 and all(x.shape == (21, 27) for x in evaluated)
    torch.testing.assert_close(torch.stack(evaluated)[..., 2:].sum(-1), torch.ones(270, 21))
    _, weights = borel.read_stage(out["out_dir"] / "online", "online")
    assert set(weights) == {"vae", "actor"}


def test_online_belief_exact_is_refused_off_the_gridworld(tmp_path, capsys):
    assert main(["run", "borel", "env=point_robot", "stage=online", "online.reward=belief_exact",
                 f"output_dir={tmp_path / 'out'}"]) == 2
    err = capsys.readouterr().err
    assert "online.reward=belief_exact" in err and "gridworld only" in err
    assert not (tmp_path / "out").exists()
    assert main(["run", "borel", "stage=online", "online.reward=belief", f"output_dir={tmp_path / 'o2'}"]) == 2
    assert "online.reward" in capsys.readouterr().err
    assert main(["run", "borel", "env=point_robot", "stage=online", "online.belief=exact",
                 f"output_dir={tmp_path / 'o3'}"]) == 2
    err = capsys.readouterr().err
    assert "online.belief=exact" in err and "gridworld only" in err
    assert main(["run", "borel", "stage=online", "online.belief=exact", "online.reward=belief_vae",
                 f"output_dir={tmp_path / 'o4'}"]) == 2
    assert "online.reward=belief_vae: it needs the VAE" in capsys.readouterr().err
    assert main(["run", "borel", "env=point_robot", "stage=online", "online.belief=decoded",
                 f"output_dir={tmp_path / 'o5'}"]) == 2
    err = capsys.readouterr().err
    assert "online.belief=decoded" in err and "multi-head reward decoder" in err
    assert not (tmp_path / "o3").exists() and not (tmp_path / "o4").exists() and not (tmp_path / "o5").exists()

# ---------------------------------------------------------------------------------------------- point robot
POINT = ["env=point_robot", "env.train_tasks=3", "env.eval_tasks=4", "collect.trials_per_task=4",
         "collect.initial_trials=2", "collect.trials_per_iteration=1", "collect.updates_per_iteration=3",
         "collect.batch_size=16", "collect.write_every=1", "vae.updates=3", "vae.batch_trials=8",
         "train.updates=4", "train.eval_interval=2", "train.transitions_per_task=8", "train.tasks_per_batch=2",
         "logger.backend=none", "progress=false", "plot=false"]


def test_the_collection_sacs_route_each_task_to_its_own_member_and_explore_uniformly_first():
    from tensordict import TensorDict

    from brl_recipes.borel.continuous import GoalSlot, UniformRandomActions, sac_batch

    goals = torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    slot = GoalSlot(goals)
    assert slot(goals[[2, 0, 1, 2]]).tolist() == [2, 0, 1, 2]
    with pytest.raises(ValueError, match="not one of the collected goals"):
        slot(torch.tensor([[0.5, 0.5]]))
    explore = UniformRandomActions(-torch.ones(2), torch.ones(2))
    td = TensorDict({"action": torch.full((4000, 2), 0.25)}, [4000])
    a = explore(td.clone())["action"]  # eps 1 (the initial trials): uniform in the bounds
    assert a.abs().max() <= 1 and a.mean().abs() < 0.05 and (a.std(0) - 1 / 3 ** 0.5).abs().max() < 0.03
    explore.eps.fill_(0.0)
    assert torch.equal(explore(td.clone())["action"], td["action"])  # eps 0: the SAC policy's own sample
    # the training batch: the state reached at an inner episode's end, the Q-target ends at the goal
    steps = TensorDict({"observation": torch.zeros(3, 2), "action": torch.zeros(3, 2), "task_id": torch.zeros(3),
                        "next": {"observation": torch.full((3, 2), 9.0), "final_observation": torch.ones(3, 2),
                                 "reward": torch.tensor([[0.0], [1.0], [0.0]])}}, [3])
    b = sac_batch(steps)
    assert torch.equal(b["next", "observation"], torch.ones(3, 2))
    assert b["next", "terminated"].squeeze(-1).tolist() == [False, True, False]


def test_point_robot_borel_runs_every_stage_with_sac(tmp_path):
    out = borel.run(load_config("borel", [*POINT, "plot=true", f"output_dir={tmp_path}"]))
    run_dir = out["out_dir"]
    ds = load_dataset(out["dataset"])
    assert ds.agent["name"] == "SAC" and ds.env["id"] == "PointRobotEnv" and ds.env["variant"] == "borel"
    assert ds.num_trials == 3 * 4 and ds.trial_length == 120
    data = ds.data.to_tensordict()
    assert (data["next", "task"] == data["task"]).all() and data["task"].shape[-1] == 2
    assert torch.allclose(data["task"][:, 0].norm(dim=-1), torch.ones(12))  # goals on the unit semicircle
    hyper = load_dataset(run_dir / "hyper_dataset")
    h = hyper.data.to_tensordict()
    torch.testing.assert_close(h["next", "hyper_state"][..., :2], h["next", "final_observation"])
    assert len(out["final"]["returns"]) == 2 and out["final"]["references"] == {}
    assert (run_dir / "behaviour.png").is_file() and (run_dir / "curves.png").is_file()
    assert (run_dir / "eval.csv").read_text().splitlines()[1].startswith("borel,")
    again = borel.run(load_config("borel", [*POINT, "stage=eval", f"inputs.policy={run_dir / 'policy'}",
                                            f"output_dir={tmp_path / 'eval'}"]))
    assert again["final"]["returns"] == out["final"]["returns"]


def test_a_killed_point_robot_collection_resumes_to_exactly_the_uninterrupted_dataset(tmp_path, monkeypatch):
    a, ta, b, tb = _killed_and_resumed(tmp_path, monkeypatch, ["stage=collect", *POINT], kill_at=3)
    assert a.num_trials == b.num_trials == 3 * 4
    assert a.manifest["tasks"] == b.manifest["tasks"] and (ta == tb).all()


@pytest.mark.parametrize("reward", ["env", "belief_vae"])
def test_online_borel_on_the_point_robot_trains_sac_from_its_buffer(tmp_path, monkeypatch, reward):
    from brl_recipes.borel.agents import OfflineAgent

    rewards = []
    update = OfflineAgent.update
    monkeypatch.setattr(OfflineAgent, "update",
                        lambda self, b: rewards.append(b["next", "reward"]) or update(self, b))
    overrides = ["env=point_robot", "stage=online", "online.frames=3840", "online.num_envs=16",
                 f"online.reward={reward}", "online.belief_samples=4",
                 "online.initial_trials=16", "online.vae_updates=2", "online.rl_updates=2",
                 "online.rl_batch_trials=4", "online.eval_interval=1", "env.eval_tasks=3", "vae.batch_trials=8",
                 "logger.backend=none", "progress=false", "plot=false", f"output_dir={tmp_path}"]
    out = borel.run(load_config("borel", overrides))
    history = out["online"]["history"]
    assert [h["frames"] for h in history] == [1920, 3840]  # 16 trials of 2 x 60 steps per iteration
    assert all(len([k for k in h if k.startswith("episode_")]) == 2 for h in history)
    assert out["online"]["references"] == {}
    sparse = torch.cat(rewards).unique()  # the collected rewards are 0 or 1; R+ is the decoder's mean prediction
    assert (sparse.tolist() in ([0.0], [0.0, 1.0], [1.0])) == (reward == "env")


def test_a_stages_bad_input_is_refused_before_the_run_folder_exists(tmp_path, capsys):
    """A stage's input (a folder that is no dataset, a raw dataset given as the state-relabelled one, a
    collect.path that cannot be written) was refused only inside the stage, after the run folder was made."""
    fake = tmp_path / "fake_ds"
    fake.mkdir()
    cases = [(["stage=vae", f"inputs.dataset={fake}"], "manifest"),
             (["stage=collect", "collect.path=/proc/nope/ds"], "collect.path"),
             (["stage=relabel", f"inputs.vae={fake}"], "manifest.json"),
             (["stage=eval", f"inputs.policy={fake}"], "manifest.json"),
             (["stage=online", f"inputs.policy={fake}"], "inputs.policy"),
             (["stage=vae", f"inputs.dataset={fake}", f"inputs.policy={fake}"], "inputs.policy")]
    for k, (args, said) in enumerate(cases):
        out = tmp_path / f"out{k}"
        assert main(["run", "borel", *args, *TINY, f"output_dir={out}"]) == 2, args
        err = capsys.readouterr().err
        assert said in err, (args, err)
        assert not out.exists(), args
