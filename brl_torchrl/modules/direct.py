"""A ``TensorDictModule`` that writes its tensor outputs without tensordict's conversion step."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule

__all__ = ["DirectTensorDictModule"]


class DirectTensorDictModule(TensorDictModule):
    """:class:`tensordict.nn.TensorDictModule` whose plain-tensor outputs are set as they are.

    tensordict 0.14 passes every output through ``TensorDict.from_any``, which for a plain tensor ends in
    ``importlib.util.find_spec("pandas")``: without pandas installed that is a search of ``sys.path`` on
    every call (about 150 µs on a 2-core CPU, several times per env step for a policy made of a few
    modules — more than the policy's own maths on 16 sub-envs). ``from_any`` returns a plain tensor
    unchanged, so setting it directly gives the same tensordict; any other output (a tensorclass, a dict,
    a tuple) takes tensordict's own path. Everything else — keys, ``inplace``, ``"_"`` out-keys, specs —
    is the parent's.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> m = DirectTensorDictModule(torch.nn.Linear(3, 2), in_keys=["x"], out_keys=["y"])
        >>> m(TensorDict(x=torch.ones(4, 3), batch_size=[4]))["y"].shape
        torch.Size([4, 2])
    """

    def _write_to_tensordict(self, tensordict: TensorDictBase, tensors, tensordict_out=None, out_keys=None):
        keys = self.out_keys_source if out_keys is None else out_keys
        if len(tensors) != len(keys) or any(type(t) is not torch.Tensor for t in tensors):
            return super()._write_to_tensordict(tensordict, tensors, tensordict_out, out_keys)
        if tensordict_out is None:
            if self.inplace is True:
                tensordict_out = tensordict
            else:
                tensordict_out = tensordict.empty() if self.inplace == "empty" else TensorDict()
        for key, value in zip(keys, tensors, strict=True):
            if key != "_":
                tensordict_out.set(key, value)
        return tensordict_out
