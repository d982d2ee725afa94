"""Scaling out collection (brl_torchrl.scaling): the policy-side belief equals VAEBelief's on the continuous
point robot; worker processes (MultiSyncCollector) and torch.distributed workers (DistributedCollector, mp
launcher) record the beliefs the trainer's encoder gives, before and after weight updates; the
distributed traffic stays on the loopback interface; bad arguments are refused with clear errors."""
from __future__ import annotations

import copy
import functools
import importlib.util
import ipaddress
import os
import subprocess

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from brl_envs import PointRobotEnv
from brl_torchrl.beliefs import PEARLPosterior, VAEBelief
from brl_torchrl.modules import ContextEncoder, TrajectoryEncoder
from brl_torchrl.scaling import make_meta_collector, policy_side_belief, sync_weights

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no telemetry, should Ray ever be imported

N, H, K = 3, 4, 2  # sub-envs per worker, inner-episode horizon, episodes per trial: trials of 8 steps
T = H * K


def _encoder(seed=0):
    torch.manual_seed(seed)
    return TrajectoryEncoder(obs_dim=2, action_dim=2, latent_dim=3, hidden_size=16, discrete_actions=False)


def _actor():
    # torch modules only: the policy is pickled for the workers
    return TensorDictModule(nn.Sequential(nn.Linear(3, 2), nn.Tanh()), in_keys=["belief_mean"],
                            out_keys=["action"])


def _point_robot(seed):
    # dense rewards: the goal, hence the belief and the actions, differ between sub-envs from the first step
    return functools.partial(PointRobotEnv, num_envs=N, horizon=H, episodes_per_trial=K, reward="dense",
                             seed=seed)


def _recomputed(encoder, batch):
    """``belief_mean`` of the main process's encoder re-run over the collected trajectories ``[B, T]``."""
    return VAEBelief(encoder).forward(batch.clone())["belief_mean"]


def _gap(encoder, batch) -> float:
    return float((_recomputed(encoder, batch) - batch["belief_mean"]).abs().max())


def _check_batch(batch, encoder, actor, envs):
    assert batch.shape == (envs, T)
    assert bool(batch["is_init"][:, 0].all()) and not bool(batch["is_init"][:, 1:].any())  # one trial each
    assert bool(batch["next", "done"][:, -1].all())
    assert _gap(encoder, batch) < 1e-5
    with torch.no_grad():  # the actions are the actor's on the recorded beliefs
        assert torch.allclose(actor.module(batch["belief_mean"]), batch["action"], atol=1e-6)


# ------------------------------------------------------------------------------------ policy-side belief
def test_policy_side_belief_equals_the_transform_on_the_continuous_point_robot(replay_actions):
    enc, actor = _encoder(), _actor()
    env_t = TransformedEnv(_point_robot(3)(), VAEBelief(enc))
    env_m, policy = policy_side_belief(_point_robot(3)(), enc, actor)
    # the policy holds the encoder itself: its weights are among the policy's (what a weight sync sends)
    assert {p.data_ptr() for p in enc.parameters()} <= {p.data_ptr() for p in policy.parameters()}
    steps = T + 3  # a whole trial, the reset, and a new trial
    actions = torch.rand(N, steps, 2) * 2 - 1

    a = env_t.rollout(steps, replay_actions(actions), break_when_any_done=False)
    b = env_m.rollout(steps, replay_actions(actions, policy.module[0]), break_when_any_done=False)
    assert bool(b["is_init"][:, T].all())
    assert torch.equal(a["observation"], b["observation"])
    assert torch.allclose(a["belief_mean"], b["belief_mean"], atol=1e-6)
    assert torch.allclose(a["belief_logvar"], b["belief_logvar"], atol=1e-6)
    assert torch.equal(a["next", "reward"], b["next", "prev_reward"])  # the same goals (dense rewards)
    assert not torch.allclose(b["belief_mean"][:, 1], b["belief_mean"][:, 0])  # the belief moves
    check_env_specs(env_m)
    # with the actor: the policy's actions are the actor's on the policy-side belief
    td = env_m.rollout(5, policy)
    assert torch.allclose(actor.module(td["belief_mean"]), td["action"], atol=1e-6)


def test_policy_side_belief_of_a_factory_is_a_picklable_factory():
    import pickle

    enc = _encoder()
    make_env, _ = policy_side_belief(_point_robot(0), enc, _actor())
    env = pickle.loads(pickle.dumps(make_env))()
    check_env_specs(env)
    assert {"prev_action", "prev_reward", "is_init", "vae_hidden"} <= set(env.reset().keys())
    # the factory carries sizes, not the encoder's weights
    assert b"fc_mean" not in pickle.dumps(make_env)


def test_a_pickled_policy_runs_one_encoder_that_weight_loads_reach():
    """What a worker receives: the embedding, the GRU and the head all read the encoder the collector
    loads weights into (VAEBeliefModule's bound-method wrappers alone would each cloudpickle a copy)."""
    import pickle

    enc = _encoder()
    env, policy = policy_side_belief(_point_robot(0)(), enc, _actor())
    remote = pickle.loads(pickle.dumps(policy))
    belief = remote.module[0]
    assert belief.module["embed"].module.encoder is belief.encoder
    assert belief.module["head"].module.encoder is belief.encoder
    assert belief.gru_module.gru is belief.encoder.gru
    with torch.no_grad():
        for p in enc.parameters():
            p.add_(0.5)
    TensorDict.from_module(policy).to_module(remote)  # a weight sync
    td = env.reset()
    h0 = enc.initial_hidden((N,))
    assert torch.allclose(remote(td.clone())["belief_mean"], enc.posterior(h0)[0])
    td = env.rollout(3, policy)[:, -1]  # a step whose belief reads a transition (embedding, GRU and head)
    assert torch.allclose(remote(td.clone())["belief_mean"], policy(td.clone())["belief_mean"], atol=1e-6)
    assert not torch.allclose(td["belief_mean"], enc.posterior(h0)[0])


# ------------------------------------------------------------------------------------ multi-process
def test_multiprocess_collection_records_the_encoders_beliefs_and_syncs_its_weights():
    enc, actor = _encoder(), _actor()
    fns = [policy_side_belief(_point_robot(seed), enc, actor)[0] for seed in (0, 1)]
    _, policy = policy_side_belief(fns[0], enc, actor)
    collector = make_meta_collector(fns, policy, frames_per_batch=2 * N * T, total_frames=4 * 2 * N * T,
                                    workers=2, backend="multiprocess")
    try:
        batches = iter(collector)
        batch = next(batches)
        _check_batch(batch, enc, actor, 2 * N)
        assert not torch.equal(batch["observation"][:N], batch["observation"][N:])  # two workers, two seeds

        # An in-place update (what an optimiser step does): the weights are in shared memory, seen at once.
        with torch.no_grad():
            for p in enc.parameters():
                p.add_(0.2)
        batch = next(batches)
        _check_batch(batch, enc, actor, 2 * N)

        # A replaced parameter is not seen by the workers until the weights are synced ...
        old = copy.deepcopy(enc)
        enc.fc_mean.weight = nn.Parameter(enc.fc_mean.weight.detach() + 1.0)
        batch = next(batches)
        assert _gap(old, batch) < 1e-5 and _gap(enc, batch) > 0.1  # stale: the old encoder's beliefs
        # ... and is after.
        sync_weights(collector)
        batch = next(batches)
        _check_batch(batch, enc, actor, 2 * N)
    finally:
        collector.shutdown()


# ------------------------------------------------------------------------------------ torch.distributed
def _process_tree(root: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry))
    tree, todo = set(), [root]
    while todo:
        pid = todo.pop()
        tree.add(pid)
        todo += children.get(pid, [])
    return tree


def _host(address: str) -> str:
    host = address.rsplit(":", 1)[0].strip("[]")
    return host.split("%", 1)[0]


def _tcp_sockets(pids: set[int]) -> list[tuple[str, str, str]]:
    """``(state, local, peer)`` of the TCP sockets (listening ones included) of the processes ``pids``."""
    out = subprocess.run(["ss", "-tanp"], capture_output=True, text=True, check=True).stdout
    sockets = []
    for line in out.splitlines()[1:]:
        fields = line.split()
        if len(fields) < 6 or "pid=" not in line:
            continue
        owners = {int(part.split(",", 1)[0]) for part in line.split("pid=")[1:]}
        if owners & pids:
            sockets.append((fields[0], fields[3], fields[4]))
    return sockets


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    ip = ipaddress.ip_address(host)
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip.is_loopback


def test_distributed_mp_collection_on_loopback(free_ports):
    import shutil

    dist = torch.distributed
    if not (dist.is_available() and dist.is_gloo_available()):
        pytest.skip("torch.distributed (gloo) is not available")
    if shutil.which("ss") is None:
        pytest.skip("needs `ss` to list the sockets")
    enc, actor = _encoder(), _actor()
    fns = [policy_side_belief(_point_robot(seed), enc, actor)[0] for seed in (0, 1)]
    _, policy = policy_side_belief(fns[0], enc, actor)
    master_addr = os.environ.get("MASTER_ADDR")
    collector = make_meta_collector(fns, policy, frames_per_batch=2 * N * T, total_frames=2 * 2 * N * T,
                                    workers=2, backend="distributed", launcher="mp", tcp_port=free_ports())
    assert os.environ.get("MASTER_ADDR") == master_addr  # the construction's variables were restored
    try:
        batches = iter(collector)
        batch = next(batches)
        _check_batch(batch, enc, actor, 2 * N)
        assert not torch.equal(batch["observation"][:N], batch["observation"][N:])

        # every TCP socket of this process and its workers is on the loopback interface; listening ones
        # may be bound to the wildcard address (TCPStore servers take no bind address)
        sockets = _tcp_sockets(_process_tree(os.getpid()))
        connected = [s for s in sockets if s[0] != "LISTEN"]
        assert len(connected) >= 2 * 2, sockets  # both workers are connected to rank 0
        for state, local, peer in sockets:
            if state == "LISTEN":
                assert _host(local) in ("*", "0.0.0.0", "::") or _loopback(_host(local)), (state, local)
            else:
                assert _loopback(_host(local)) and _loopback(_host(peer)), (state, local, peer)

        # the collector sends the current weights before each batch
        with torch.no_grad():
            enc.fc_mean.weight.add_(1.0)
        sync_weights(collector)
        batch = next(batches)
        _check_batch(batch, enc, actor, 2 * N)
    finally:
        collector.shutdown()


# ------------------------------------------------------------------------------------ local and errors
def test_local_backend_accepts_the_env_transform():
    enc = _encoder()
    env = TransformedEnv(_point_robot(0)(), VAEBelief(enc))
    actor = _actor()
    collector = make_meta_collector(env, actor, frames_per_batch=N * T, total_frames=2 * N * T)
    for batch in collector:
        assert batch.shape == (N, T) and _gap(enc, batch) < 1e-5
        sync_weights(collector)  # nothing to send: the collector runs the trainer's objects
    collector.shutdown()


def test_bad_arguments_are_refused():
    enc, actor = _encoder(), _actor()
    make_env, policy = policy_side_belief(_point_robot(0), enc, actor)
    kw = dict(frames_per_batch=2 * N * T, total_frames=2 * N * T)
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        make_meta_collector(make_env, policy, workers=0, backend="multiprocess", **kw)
    with pytest.raises(ValueError, match=r"backend must be one of \('local', 'multiprocess', 'distributed'\)"):
        make_meta_collector(make_env, policy, backend="ray", **kw)
    with pytest.raises(ValueError, match="backend='local' runs in this process: workers must be 1"):
        make_meta_collector(make_env, policy, workers=2, **kw)
    if importlib.util.find_spec("submitit") is None:
        with pytest.raises(ImportError, match="needs the submitit package"):
            make_meta_collector(make_env, policy, workers=2, backend="distributed", launcher="submitit", **kw)
    with pytest.raises(ValueError, match="launcher must be one of"):
        make_meta_collector(make_env, policy, workers=2, backend="distributed", launcher="slurm", **kw)
    with pytest.raises(ValueError, match=r"frames_per_batch=50 must be a multiple of workers × sub-envs = 2 × 3"):
        make_meta_collector(make_env, policy, workers=2, backend="multiprocess", frames_per_batch=50,
                            total_frames=100)
    with pytest.raises(ValueError, match="total_frames=72 must be a multiple of frames_per_batch=48"):
        make_meta_collector(make_env, policy, workers=2, backend="multiprocess", frames_per_batch=48,
                            total_frames=72)
    with pytest.raises(ValueError, match="total_frames must be -1"):
        make_meta_collector(make_env, policy, workers=2, backend="multiprocess", frames_per_batch=48,
                            total_frames=24)
    with pytest.raises(ValueError, match="a list of 3 callables but workers=2"):
        make_meta_collector([make_env] * 3, policy, workers=2, backend="multiprocess", **kw)
    with pytest.raises(ValueError, match="not an env"):
        make_meta_collector(make_env(), policy, workers=2, backend="multiprocess", **kw)
    # VAEBelief in a worker's env would run a stale encoder copy: told to compute the belief policy-side
    with_transform = functools.partial(_with_vae_belief, _point_robot(0), enc)
    for backend in ("multiprocess", "distributed"):
        with pytest.raises(ValueError, match=r"stale copy of the encoder.*policy_side_belief"):
            make_meta_collector(with_transform, actor, workers=2, backend=backend, **kw)
    # PEARL's posterior holds the encoder the critic trains: the same stale copy, refused too
    pearl = functools.partial(_with_pearl_posterior, _point_robot(0), ContextEncoder(2, 2, layers=[8]))
    for backend in ("multiprocess", "distributed"):
        with pytest.raises(ValueError, match=r"holds a PEARLPosterior transform.*stale copy.*backend='local'"):
            make_meta_collector(pearl, actor, workers=2, backend=backend, **kw)
    # every worker's env is looked at, not only the first one's
    with pytest.raises(ValueError, match="holds a VAEBelief transform"):
        make_meta_collector([make_env, with_transform], policy, workers=2, backend="multiprocess", **kw)
    with pytest.raises(ValueError, match=r"different numbers of sub-envs \[3, 2\]"):
        two = functools.partial(PointRobotEnv, num_envs=2, horizon=H, episodes_per_trial=K)
        make_meta_collector([make_env, two], policy, workers=2, backend="multiprocess", **kw)
    with pytest.raises(TypeError, match="TrajectoryEncoder"):
        policy_side_belief(make_env, nn.GRU(3, 4), actor)
    with pytest.raises(TypeError, match="EnvBase or a callable"):
        policy_side_belief(3, enc, actor)


def _with_pearl_posterior(make_env, encoder):
    return TransformedEnv(make_env(), PEARLPosterior(encoder))


def _with_vae_belief(make_env, encoder):
    return TransformedEnv(make_env(), VAEBelief(encoder))
