"""Every recipe's config is checked against its schema before anything is built or written: a bad value
or an unknown key is one line naming the field and what is allowed, exit status 2, no traceback, and no
file left behind. Each case is one a user tried (the validation issue's CLI cases)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from brl_recipes.cli import main

ROOT = Path(__file__).resolve().parents[1]

CASES = [
    # planning
    ("planning", ["epsilon=inf"], "epsilon=inf: must be a finite number >= 1e-12 and <= 1"),
    ("planning", ["epsilon=true"], "epsilon=True: must be a finite number"),
    ("planning", ["epsilon=1e-300"], "epsilon=1e-300: must be a number >= 1e-12"),
    ("planning", ["domains=[]"], "domains=[]: must be a non-empty list, each one of chain, double_loop"),
    ("planning", ["domains=chain"],
     "domains='chain': must be a list of strings (for one item write domains=[chain])"),
    ("planning", ["domains=[chain,atlantis]"], "domains.1='atlantis': must be one of chain"),
    ("planning", ["seed=1.5"], "seed=1.5: must be an integer >= 0"),
    ("planning", ["seed=abc"], "seed='abc': must be an integer >= 0"),
    ("planning", ["device=nosuchdevice"], "device='nosuchdevice': not a torch device name"),
    ("planning", ["+epsilonn=5"], "unknown key 'epsilonn' (did you mean 'epsilon'?)"),
    ("planning", ["num_sampled_tasks=1"], "num_sampled_tasks=1: must be an integer >= 2"),
    ("planning", ["logger.backend=mlflow"],
     "logger.backend='mlflow': must be one of wandb, csv, tensorboard, none"),
    ("planning", ["+logger.backnd=csv"], "unknown key 'logger.backnd' (did you mean 'logger.backend'?)"),
    ("planning", ["output_dir=/proc/nope"], "output_dir='/proc/nope': /proc is not writable"),
    # varibad / rl2 (TorchRL's names: the reference's ppo.gamma is loss.gamma here)
    ("varibad", ["+ppo.gama=0.5"], "unknown key 'ppo'; valid keys here:"),
    ("varibad", ["+loss.gama=0.5"], "unknown key 'loss.gama' (did you mean 'loss.gamma'?)"),
    ("varibad", ["loss.gamma=1.5"], "loss.gamma=1.5: must be a number >= 0 and <= 1"),
    ("varibad", ["loss.gamma=-0.1"], "loss.gamma=-0.1: must be a number >= 0 and <= 1"),
    ("varibad", ["loss.ppo_epochs=0"], "loss.ppo_epochs=0: must be an integer >= 1"),
    ("varibad", ["loss.clip_epsilon=-1"], "loss.clip_epsilon=-1.0: must be a number > 0 and <= 1"),
    ("varibad", ["vae.batch_trials=0"], "vae.batch_trials=0: must be an integer >= 1"),
    ("varibad", ["collector.total_frames=inf"], "collector.total_frames=inf: must be an integer >= 1"),
    ("varibad", ["collector.total_frames=1.5"], "collector.total_frames=1.5: must be an integer >= 1"),
    ("varibad", ["threads=0"], "threads=0: must be an integer >= 1"),
    ("varibad", ["optim.lr=abc"], "optim.lr='abc': must be a finite number > 0"),
    ("varibad", ["vae.hidden_size=abc"], "vae.hidden_size='abc': must be an integer >= 1"),
    ("varibad", ["network.layers=[32,0]"], "network.layers.1=0: must be an integer >= 1"),
    ("varibad", ["seed=abc"], "seed='abc': must be an integer"),
    ("varibad", ["device=nosuchdevice"], "device='nosuchdevice': not a torch device name"),
    ("varibad", ["agent=wizard"], "agent='wizard': must be one of varibad, rl2, oracle, belief_oracle"),
    ("varibad", ["resume=/no/such/checkpoint.pt"], "resume='/no/such/checkpoint.pt': no such checkpoint file"),
    # the continuous families: unknown env, tasks outside their support, model files, agent / env mismatches
    ("varibad", ["env=mars"], "Could not find 'env/mars'"),
    ("varibad", ["env=cheetah_vel", "+env.task.low=2", "+env.task.high=1"],
     "env.task: cheetah_vel: the target velocity range needs 0 <= low < high, got low=2, high=1"),
    ("varibad", ["env=cheetah_vel", "+env.task.speed=1"], "env.task: cheetah_vel: unknown task parameter 'speed'"),
    ("varibad", ["env=ant_goal", "+env.task.radius=-3"], "env.task: ant_goal: the goal disc's radius must be > 0"),
    ("rl2", ["env=hopper_rand_params", "+env.task.log_scale=0"], "env.task: hopper_rand_params: log_scale"),
    ("varibad", ["env=point_robot", "+env.task.goal_radius=-0.2"],
     "env.task: goal_radius must be a finite number > 0"),
    ("varibad", ["env=point_robot", "+env.task.low=1"], "env.task.low: unknown task parameter of the point robot"),
    ("varibad", ["env=cheetah_vel", "env.xml_file=/no/such/model.xml"],
     "env.xml_file: cheetah_vel: xml_file '/no/such/model.xml': no such MuJoCo model file"),
    ("varibad", ["env=point_robot", "vae.decode_reward=false"],
     "vae.decode_reward=false: variBAD needs a decoder"),
    ("varibad", ["env=point_robot", "vae.state_decoder_layers=[64]"],
     "vae.state_decoder_layers=[64]: the state decoder's layers, but vae.decode_state=false"),
    ("varibad", ["env=point_robot", "agent=belief_oracle"],
     "agent=belief_oracle: the exact goal posterior exists"),
    ("varibad", ["env=point_robot", "vae.reward_decoder=multihead"],
     "vae.reward_decoder=multihead: one Bernoulli head per grid cell is for the gridworld"),
    ("varibad", ["env=point_robot", "env.size=5"], "env.size=5: only the gridworld has a size"),
    ("varibad", ["env=cheetah_vel", "env.reward=dense"],
     "env.reward=dense: only the point robot has a dense reward"),
    ("varibad", ["env.reward=dense"], "env.reward=dense: only the point robot has a dense reward"),
    ("varibad", ["network.distribution=normal"],
     "network.distribution='normal': the distribution of continuous actions; the gridworld's actions are"),
    ("varibad", ["env=point_robot", "network.distribution=beta"],
     "network.distribution='beta': must be one of tanh_normal, normal"),
    ("varibad", ["env=point_robot", "env.variant=fancy"],
     "env.variant='fancy': must be one of varibad, borel, pearl"),
    ("varibad", ["env=point_robot", "env.variant=null"], "env.variant=None: the point robot needs one of"),
    ("varibad", ["env.variant=borel"], "env.variant='borel': the gridworld takes no variant"),
    ("varibad", ["env=point_robot", "vae.decoder_inputs=[next_state,goal]"],
     "vae.decoder_inputs.1='goal': must be one of state, action, next_state"),
    ("varibad", ["loss.entropy_coef_episodes=[0.05,-1]"],
     "loss.entropy_coef_episodes.1=-1.0: must be a number >= 0"),
    ("varibad", ["loss.entropy_coef_episodes=[]"], "loss.entropy_coef_episodes=[]: must be a non-empty list"),
    ("varibad", ["loss.entropy_coef_episodes_end=[0.01]"],
     "loss.entropy_coef_episodes_end=[0.01]: the end of a schedule that starts at "
     "loss.entropy_coef_episodes=None"),
    ("varibad", ["loss.entropy_coef_episodes=[0.1,0.01]", "loss.entropy_coef_episodes_end=[0.01]"],
     "loss.entropy_coef_episodes_end=[0.01]: the end of a schedule that starts at "
     "loss.entropy_coef_episodes=[0.1, 0.01]; it needs one coefficient per entry there"),
    ("varibad", ["loss.entropy_coef_episodes=[0.1,0.01]", "loss.entropy_coef_episodes_end=[0.01,-2]"],
     "loss.entropy_coef_episodes_end.1=-2.0: must be a number >= 0"),
    ("rl2", ["loss.minibatches=5"], "loss.minibatches=5: for agent=rl2 it must divide env.num_envs=32"),
    ("varibad", ["vae.buffer_trials=4", "vae.batch_trials=8"],
     "vae.batch_trials=8: larger than vae.buffer_trials=4, the most trials the VAE's buffer holds"),
    ("varibad", ["collector.noisy_first_episodes=0", "loss.minibatches=7"],
     "loss.minibatches=7: it must divide the batch's env.num_envs x"),
    ("varibad", ["loss.minibatches=100000"], "loss.minibatches=100000: it must divide the batch's env.num_envs x"),
    ("rl2", ["collector.noisy_first_episodes=0.5"],
     "collector.noisy_first_episodes=0.5: noisy first episodes need a non-recurrent agent"),
    ("varibad", ["collector.noisy_epsilon=2"], "collector.noisy_epsilon=2"),
    ("rl2", ["+rl2.hiden_size=3"], "unknown key 'rl2.hiden_size' (did you mean 'rl2.hidden_size'?)"),
    # classical: nested agent parameters included
    ("classical", ["preset.experiments.0.agents.4.epsilon=-0.1"],
     "preset.experiments.0.agents.4.epsilon=-0.1: must be a number >= 0 and <= 1"),
    ("classical", ["preset.experiments.1.domain=russell_norvig"],
     "preset.experiments.1.domain='russell_norvig': a domain with terminal states does not fit"),
    ("classical", ["preset.experiments.2.domain=taxi", "+preset.experiments.2.episode_length=50"],
     "preset.experiments.2.domain='taxi': a domain with terminal states does not fit"),
    ("classical", ["preset.experiments.0.agents.4.lr=abc"],
     "preset.experiments.0.agents.4.lr='abc': must be a finite"),
    ("classical", ["+preset.experiments.0.agents.4.gama=0.5"],
     "agent 'q_learning' has no parameter 'gama' (did you mean 'gamma'?)"),
    ("classical", ["preset.experiments.0.agents.3.schedule=weekly"],
     "preset.experiments.0.agents.3.schedule='weekly': must be one of episode, steps, doubling"),
    ("classical", ["+preset.experiments.0.agents.1.solver=simplex"],
     "preset.experiments.0.agents.1.solver='simplex': must be one of value_iteration, policy_iteration"),
    ("classical", ["preset.experiments.0.steps=0"], "preset.experiments.0.steps=0: must be an integer >= 1"),
    ("classical", ["preset.experiments.0.discount=1.5"],
     "preset.experiments.0.discount=1.5: must be a number > 0 and < 1"),
    ("classical", ["preset.experiments.0.domain_kwargs.alpha=-1"], "alpha must be a finite number > 0"),
    ("classical", ["preset=atlantis"], "available in 'preset': bandit, bbrl, classical"),
    # accepted before and unread
    ("classical", ["+preset.experiments.0.belief_alpha=50"],
     "preset.experiments.0.belief_alpha=50.0: only for belief: full or sparse"),
    ("classical", ["preset=bandit", "+preset.experiments.0.episode_length=10"],
     "preset.experiments.0.episode_length=10: a bandit"),
    ("classical", ["runs=1"], "runs=1: must be an integer >= 2"),
    ("classical", ["experiments=[nope]"], "experiments=['nope']: unknown ['nope']"),
    ("classical", ["+typo=1"], "unknown key 'typo'"),
    ("classical", ["device=nosuchdevice"], "device='nosuchdevice': not a torch device name"),
]


@pytest.mark.parametrize(("recipe", "overrides", "message"), CASES,
                         ids=[f"{r}:{' '.join(o)}" for r, o, _ in CASES])
def test_bad_config_is_refused_before_anything_is_written(tmp_path, capsys, recipe, overrides, message):
    out = tmp_path / "out"
    args = ["run", recipe, *overrides]
    if not any(o.startswith("output_dir=") for o in overrides):
        args.append(f"output_dir={out}")
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"brl run {recipe}: error: ")
    assert message in err, err
    assert "Traceback" not in err and err.count("\n") == 1
    assert not out.exists()  # no run folder, no wandb folder, no result


def test_a_shipped_config_passes_its_schema():
    from brl_recipes.classical.classical import check_config as check_classical
    from brl_recipes.cli import load_config
    from brl_recipes.planning.planning import check_config as check_planning
    from brl_recipes.varibad.utils import check_config as check_meta

    assert check_planning(load_config("planning"))["epsilon"] == 1e-10
    assert check_meta(load_config("varibad"))["collector"]["total_frames"] == 20_000_000  # 2.0e7 in yaml
    assert check_meta(load_config("rl2", ["env=gridworld3"]))["env"]["size"] == 3
    from brl_recipes.varibad.tasks import ENVS

    for env in sorted(p.stem for p in (ROOT / "recipes" / "varibad" / "env").glob("*.yaml")):
        for agent in ("varibad", "rl2"):  # variBAD also on the families whose robot falls (since 2026-12-25)
            checked = check_meta(load_config("varibad", [f"env={env}", f"agent={agent}"]))
            assert checked["env"]["name"] in ENVS and checked["env"]["label"]
    for preset in ("classical", "poupart2006", "guez2012", "osband2013", "bbrl", "bandit"):
        assert check_classical(load_config("classical", [f"preset={preset}"]))["preset"]["name"] == preset


def test_a_reference_mismatch_is_a_nonzero_exit(tmp_path, capsys):
    """``epsilon=1`` is an allowed tolerance, too loose for the anchors: the table says MISMATCH, the results
    are written, and the command exits 1."""
    out = tmp_path / "out"
    assert main(["run", "planning", "domains=[chain]", "epsilon=1.0", "logger.backend=none",
                 f"output_dir={out}"]) == 1
    captured = capsys.readouterr()
    assert "MISMATCH" in captured.out
    assert "a reproduced value mismatches its reference (exit status 1)" in captured.err
    assert len(list(out.rglob("planning.csv"))) == 1
    assert main(["run", "planning", "domains=[chain]", "logger.backend=none", f"output_dir={out}"]) == 0


def test_the_hydra_script_refuses_a_bad_config_and_leaves_no_run_folder(tmp_path):
    """``python recipes/planning/planning.py``: Hydra makes the run folder before the recipe starts; a
    refused config removes it again, exits 2, and prints no traceback."""
    out = tmp_path / "out"
    cmd = [sys.executable, str(ROOT / "recipes" / "planning" / "planning.py"), "epsilon=-1", f"output_dir={out}",
           "logger.backend=none"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "epsilon=-1.0: must be a" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists() or not any(out.iterdir())


def test_for_agent_gives_one_agent_its_own_family_setting_and_refuses_a_malformed_call():
    """``${for_agent:${agent},{rl2: 32},16}``: 32 for RL², 16 for every other agent; choices that are not a
    mapping are a ConfigError that says what the resolver needs."""
    from omegaconf import OmegaConf

    from brl_recipes.schema import ConfigError, config_dict
    from brl_torchrl.results import register_resolvers

    register_resolvers()
    cfg = OmegaConf.create({"agent": "rl2", "n": "${for_agent:${agent},{rl2: 32},16}"})
    assert config_dict(cfg)["n"] == 32
    cfg.agent = "varibad"
    assert config_dict(cfg)["n"] == 16
    bad = OmegaConf.create({"agent": "rl2", "n": "${for_agent:${agent},32,16}"})
    with pytest.raises(ConfigError, match=r"for_agent: the choices must be a mapping \{agent: value\}, got 32"):
        config_dict(bad)
