"""``DirectTensorDictModule``: tensordict's ``TensorDictModule`` without the per-output ``from_any`` step."""
import importlib.util

import pytest
import torch
from tensordict import TensorDict, tensorclass
from tensordict.nn import TensorDictModule
from torch import nn

from brl_torchrl.modules import DirectTensorDictModule


class _Two(nn.Module):
    def forward(self, x, y):
        return x + y, (x * y).sum(-1, keepdim=True)


def _td():
    torch.manual_seed(0)
    return TensorDict(x=torch.randn(4, 3), nested=TensorDict(y=torch.randn(4, 3), batch_size=[4]), batch_size=[4])


@pytest.mark.parametrize("inplace", [True, False, "empty"])
@pytest.mark.parametrize("out_keys", [["s", ("out", "p")], ["s", "_"]])
def test_direct_module_gives_the_parents_tensordict(inplace, out_keys):
    kwargs = dict(in_keys=["x", ("nested", "y")], out_keys=out_keys, inplace=inplace)
    ours, theirs = DirectTensorDictModule(_Two(), **kwargs)(_td()), TensorDictModule(_Two(), **kwargs)(_td())
    assert set(ours.keys(True, True)) == set(theirs.keys(True, True))
    assert "_" not in ours.keys()
    assert (ours == theirs).all()
    # an output tensordict given by the caller is written into
    out = TensorDict(batch_size=[4])
    assert DirectTensorDictModule(_Two(), **kwargs)(_td(), tensordict_out=out) is out and "s" in out.keys()


def test_direct_module_skips_tensordicts_pandas_lookup(monkeypatch):
    """tensordict's ``from_any`` looks pandas up on every plain-tensor output; this module never does."""
    def refuse(name, *args, **kwargs):
        raise AssertionError(f"find_spec({name!r}) called")

    module = DirectTensorDictModule(nn.Linear(3, 2), in_keys=["x"], out_keys=["y"])
    monkeypatch.setattr(importlib.util, "find_spec", refuse)
    assert module(_td())["y"].shape == (4, 2)


@tensorclass
class _Pair:
    a: torch.Tensor


def test_direct_module_leaves_other_outputs_to_tensordict():
    """A tensorclass (or any non-plain-tensor) output goes through the parent's conversion."""
    kwargs = dict(in_keys=["x"], out_keys=["pair"])
    make = lambda x: _Pair(a=x * 2, batch_size=x.shape[:1])  # noqa: E731
    ours, theirs = DirectTensorDictModule(make, **kwargs)(_td()), TensorDictModule(make, **kwargs)(_td())
    assert type(ours.get("pair")) is type(theirs.get("pair"))
    assert torch.equal(ours.get("pair").a, theirs.get("pair").a)
