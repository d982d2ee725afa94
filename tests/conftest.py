import os
import random
import socket

import pytest
import torch


class ReplayActions(torch.nn.Module):
    """A policy that plays a fixed action sequence: ``actions[:, t % T]`` at its ``t``-th call, after
    running the module ``pre`` (e.g. a policy-side belief) on the tensordict if given; the same actions
    in several envs make their rollouts comparable."""

    def __init__(self, actions: torch.Tensor, pre=None):
        super().__init__()
        self.actions, self.t, self.pre = actions, 0, pre

    def forward(self, td):
        if self.pre is not None:
            self.pre(td)
        td["action"] = self.actions[:, self.t % self.actions.shape[1]]
        self.t += 1
        return td


@pytest.fixture
def replay_actions():
    """:class:`ReplayActions`, the class (``replay_actions(actions, pre=None)`` builds one)."""
    return ReplayActions


def _free_ports(n=3):
    """A port p with p … p+n-1 free on 127.0.0.1 (the collector, its store and the weight-sync store)."""
    for _ in range(100):
        base = random.randint(20000, 40000)
        socks = []
        try:
            for port in range(base, base + n):
                socks.append(socket.socket())
                socks[-1].bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    pytest.skip("no free TCP ports")


@pytest.fixture
def free_ports():
    """``free_ports(n=3)``: a port p with p … p+n-1 free on 127.0.0.1, for torch.distributed's rank 0."""
    return _free_ports


def _torch_threads() -> int:
    """The machine's cores shared among pytest-xdist's workers (all of them when the suite runs alone)."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    return max(1, min(2, (os.cpu_count() or 1) // workers))


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(_torch_threads())
    yield


@pytest.fixture(autouse=True, scope="session")
def _mujoco_warnings_as_python_warnings():
    """gymnasium's MuJoCo envs (built by the tests that compare with them) compile models whose warnings
    MuJoCo would append to a MUJOCO_LOG.TXT in the working directory: route them to Python warnings."""
    import warnings

    try:
        import mujoco
    except ImportError:  # pragma: no cover
        yield
        return
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda msg: warnings.warn(f"MuJoCo: {msg}", RuntimeWarning, stacklevel=2))
    yield
    mujoco.set_mju_user_warning(previous)
