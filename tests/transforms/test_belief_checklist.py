"""TorchRL's transform checklist (the cases its own test suite runs for every transform) over every
belief transform of the library and RL²'s inputs: a single env, inside and outside a SerialEnv and a
ParallelEnv, no env, a Compose, a module over stored trajectories, a replay buffer, and rollouts with
partial resets.

One ParallelEnv is shared by the whole module (spawn start-up is slow): its two workers (trials of
different lengths, hence partial resets) hold every transform allowed in a worker, with ``w_``-prefixed
keys, and each transform under test is also put on the outer env with its default keys."""
from __future__ import annotations

import functools

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import Compose, EnvCreator, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import varibad_gridworld
from brl_torchrl.beliefs import DirichletBelief, ExplorationBonus, GoalPosterior, VAEBelief
from brl_torchrl.modules import TrajectoryEncoder
from brl_torchrl.transforms import RL2Inputs

NAMES = ["dirichlet", "bonus", "goal", "vae", "rl2"]
S, A = 25, 5
#: the keys each transform writes (stripped from stored data before its forward recomputes them)
KEYS = {
    "dirichlet": ["transition_counts", "belief"],
    "bonus": ["bonus_counts", "extrinsic_reward"],
    "goal": ["goal_posterior"],
    "vae": ["vae_hidden", "belief_mean", "belief_logvar"],
    "rl2": ["prev_action", "prev_reward", "prev_inner_done"],
}
#: the statistics carried from step to step (reset per sub-env at trial start only)
CARRIED = {"dirichlet": ["transition_counts"], "bonus": ["bonus_counts"], "goal": ["goal_posterior"],
           "vae": ["vae_hidden"], "rl2": ["prev_action", "prev_reward", "prev_inner_done"]}
_ENCODER = {}


def encoder():
    if "enc" not in _ENCODER:
        torch.manual_seed(0)
        _ENCODER["enc"] = TrajectoryEncoder(obs_dim=S, action_dim=A, latent_dim=3, hidden_size=8)
    return _ENCODER["enc"]


def make_transform(name: str, env: bool = True, prefix: str = ""):
    """The transform ``name``; ``env=False``: sizes given, for use with no env."""
    if name == "dirichlet":
        return DirichletBelief(None if env else S, None if env else A, outputs=("counts", "features"),
                               counts_key=prefix + "transition_counts", features_key=prefix + "belief")
    if name == "bonus":
        return ExplorationBonus(0.0 if prefix else 1.0, counts_key=prefix + "bonus_counts",
                                extrinsic_reward_key=prefix + "extrinsic_reward",
                                num_states=None if env else S, num_actions=None if env else A)
    if name == "goal":
        return GoalPosterior(varibad_gridworld(), posterior_key=prefix + "goal_posterior")
    if name == "vae":
        return VAEBelief(encoder(), hidden_key=prefix + "vae_hidden", mean_key=prefix + "belief_mean",
                         logvar_key=prefix + "belief_logvar")
    return RL2Inputs(prefix=prefix + "prev_" if prefix else "prev_", num_actions=None if env else A)


def make_base(num_envs=1, horizon=3, seed=0):
    return TabularBAMDPEnv(varibad_gridworld(), num_envs, episodes_per_trial=2, horizon=horizon,
                           observation_mode="one_hot", tasks="prior", seed=seed)


def make_env(name: str, horizon: int = 3, seed: int = 0):
    return TransformedEnv(make_base(1, horizon, seed), make_transform(name))


def make_worker(horizon: int = 3, seed: int = 0):
    """A worker env holding every transform allowed in a worker (w_-prefixed keys, a zero bonus, last: a belief
    of the env's reward is refused after a bonus)."""
    names = sorted((n for n in NAMES if n != "vae"), key=lambda n: n == "bonus")
    return TransformedEnv(make_base(1, horizon, seed), Compose(*[make_transform(n, prefix="w_") for n in names]))


def staggered(transform=None):
    """Two sub-envs whose trials last 6 and 8 steps: rollouts reset them at different steps."""
    env = SerialEnv(2, [functools.partial(make_base, 1, 3, 0), functools.partial(make_base, 1, 4, 1)])
    return env if transform is None else TransformedEnv(env, transform)


def strip(name: str, td, prefix: str = ""):
    """Stored data without the transform's keys (for the bonus: the env's reward back)."""
    td = td.clone()
    if name == "bonus":
        td["next", "reward"] = td["next", prefix + "extrinsic_reward"]
    for key in KEYS[name]:
        for k in (prefix + key, ("next", prefix + key)):
            if k in td.keys(True):
                td.del_(k)
    return td


def assert_same(name, got, want, prefix=""):
    for key in KEYS[name]:
        assert ("next", prefix + key) in want.keys(True)
        for k in (prefix + key, ("next", prefix + key)):
            if k not in want.keys(True):  # e.g. the extrinsic reward: under "next" only
                continue
            assert k in got.keys(True), k
            if name == "vae":
                torch.testing.assert_close(got[k], want[k], rtol=1e-5, atol=1e-5, msg=str(k))
            else:
                assert torch.equal(got[k], want[k]), k
    if name == "bonus":
        assert torch.equal(got["next", "reward"], want["next", "reward"])


def rollout_with(env, steps=20, seed=0):
    torch.manual_seed(seed)
    return env.rollout(steps, break_when_any_done=False)


def check_trial_resets(td, keys):
    """Carried statistics: after a trial end the sub-env restarts from its initial value, else the next
    step starts from the value reached."""
    done = td["next", "done"].squeeze(-1)
    for key in keys:
        root, nxt = td[key], td["next", key]
        init = root[:, :1].expand_as(root)
        for b in range(done.shape[0]):
            for t in range(done.shape[1] - 1):
                want = init[b, t + 1] if done[b, t] else nxt[b, t]
                assert torch.equal(root[b, t + 1], want), (key, b, t)
    assert bool(done.any()) and not bool(done.all(0).any()), "the rollout must hold partial resets"


@pytest.fixture(scope="module")
def parallel():
    """One ParallelEnv for the module: workers with every worker-allowed transform (w_ keys)."""
    env = ParallelEnv(2, [EnvCreator(functools.partial(make_worker, 3, 0)),
                          EnvCreator(functools.partial(make_worker, 4, 1))], mp_start_method="spawn")
    yield env
    env.close()


@pytest.fixture(scope="module")
def parallel_rollout(parallel):
    check_env_specs(parallel)
    return rollout_with(parallel, 20)


# ---------------------------------------------------------------------------------- the checklist
@pytest.mark.parametrize("name", NAMES)
def test_single_env(name):
    env = TransformedEnv(make_base(2), make_transform(name))
    check_env_specs(env)
    td = env.rollout(5)
    for key in KEYS[name]:
        assert ("next", key) in td.keys(True)


@pytest.mark.parametrize("name", NAMES)
def test_inside_serial_env(name):
    env = SerialEnv(2, [functools.partial(make_env, name, 3, 0), functools.partial(make_env, name, 4, 1)])
    check_env_specs(env)
    check_trial_resets(rollout_with(env), CARRIED[name])


@pytest.mark.parametrize("name", NAMES)
def test_outside_serial_env(name):
    env = staggered(make_transform(name))
    check_env_specs(env)
    check_trial_resets(rollout_with(env), CARRIED[name])


@pytest.mark.parametrize("name", NAMES)
def test_inside_parallel_env(name, parallel, parallel_rollout):
    if name == "vae":
        # a worker's encoder copy would go stale: refused, naming the policy-side module
        with pytest.raises(RuntimeError, match="VAEBeliefModule"):
            ParallelEnv(2, functools.partial(make_env, "vae"), mp_start_method="spawn")
        with pytest.raises(RuntimeError, match="VAEBeliefModule"):
            ParallelEnv(2, EnvCreator(functools.partial(make_env, "vae")), mp_start_method="spawn")
        return
    td = parallel_rollout
    check_trial_resets(td, ["w_" + k for k in CARRIED[name]])
    # the workers' online statistics equal the stored-data recomputation
    got = make_transform(name, env=False, prefix="w_")(strip(name, td, prefix="w_"))
    assert_same(name, got, td, prefix="w_")


@pytest.mark.parametrize("name", NAMES)
def test_outside_parallel_env(name, parallel):
    env = TransformedEnv(parallel, make_transform(name))
    check_env_specs(env)
    check_trial_resets(rollout_with(env), CARRIED[name])


@pytest.mark.parametrize("name", NAMES)
def test_no_env(name):
    online = rollout_with(staggered(make_transform(name)))
    got = make_transform(name, env=False)(strip(name, online))
    assert_same(name, got, online)


@pytest.mark.parametrize("name", NAMES)
def test_compose(name):
    env = staggered(Compose(make_transform(name)))
    check_env_specs(env)
    online = rollout_with(env)
    check_trial_resets(online, CARRIED[name])
    got = Compose(make_transform(name, env=False))(strip(name, online))
    assert_same(name, got, online)


@pytest.mark.parametrize("name", NAMES)
def test_module_over_stored_trajectories(name):
    """The env's own transform as a module: stored-data beliefs equal the online ones."""
    env = staggered(make_transform(name))
    online = rollout_with(env)
    got = env.transform(strip(name, online))
    assert_same(name, got, online)
    with pytest.raises(ValueError, match="trajectories"):
        env.transform(TensorDict({}, batch_size=[]))


@pytest.mark.parametrize("name", NAMES)
def test_replay_buffer(name):
    online = rollout_with(staggered(make_transform(name)), 16)
    rb = ReplayBuffer(storage=LazyTensorStorage(4), transform=make_transform(name, env=False), batch_size=2)
    rb.extend(strip(name, online))  # two stored trajectories of 16 steps
    sample, info = rb.sample(return_info=True)
    assert_same(name, sample, online[torch.as_tensor(info["index"])])


@pytest.mark.parametrize("name", NAMES)
def test_rollout_with_partial_resets(name):
    env = staggered(make_transform(name))
    td = env.reset()
    mask = torch.tensor([[True], [False]])
    for _ in range(3):
        td = env.step_mdp(env.step(env.rand_action(td)))
    before = td.clone()
    out = env.reset(td.set("_reset", mask))
    init = env.reset()
    for key in CARRIED[name]:
        assert torch.equal(out[key][0], init[key][0]), key
        assert torch.equal(out[key][1], before[key][1]), key
    check_trial_resets(rollout_with(env, 20), CARRIED[name])


@pytest.mark.parametrize("name", NAMES)
def test_a_skipped_sub_env_keeps_the_transforms_state(name):
    """TorchRL's partial steps (here ``ConditionalSkip`` skipping sub-env 1 at every step): the transform runs
    on the stepping sub-envs only — the skipped one keeps its reset statistics and outputs, the other gets
    exactly what it gets without the skip."""
    from torchrl.envs import ConditionalSkip

    def build(skip):
        base = TabularBAMDPEnv(varibad_gridworld(), 2, episodes_per_trial=2, horizon=3,
                               observation_mode="one_hot", tasks="prior", seed=0)
        skipper = ConditionalSkip(lambda td: torch.tensor([False, True]))
        parts = [make_transform(name)] + ([skipper] if skip else [])
        return TransformedEnv(base, Compose(*parts))

    env, ref = build(True), build(False)
    td, tdr = env.reset(), ref.reset()
    at_reset = td.clone()
    torch.manual_seed(0)
    actions = [env.action_spec.rand() for _ in range(7)]
    for action in actions:  # crosses an inner episode end and the trial's end
        td["action"], tdr["action"] = action, action.clone()
        td, tdr = env.step(td), ref.step(tdr)
        td.pop("_step", None)
        for key in KEYS[name]:
            now = td["next", key]
            if key in at_reset.keys():
                assert torch.equal(now[1], at_reset[key][1]), key
            else:  # a reward-like key, not carried: zero for the skipped step
                assert not now[1].any(), key
            # (allclose: the encoder's matrix products on 1 row and on 2 may round differently)
            assert torch.allclose(now[0], tdr["next", key][0], rtol=1e-5, atol=1e-6), key
        assert not td["next", "reward"][1].any()
        td, tdr = env.step_mdp(td), ref.step_mdp(tdr)
