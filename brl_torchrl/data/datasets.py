"""Offline meta-RL datasets of whole trials, as memory-mapped TorchRL storages with a manifest.

BOReL (Dorfman, Shenfeld & Tamar 2021, "Offline Meta Reinforcement Learning -- Identifiability
Challenges and Effective Data Collection Strategies") learns from a fixed set of trials per training
task, each collected by an agent trained on that task. A dataset here is a directory::

    <path>/manifest.json        format, env, agent, tasks, schema, per-file sha256, versions
    <path>/trials/...           one TensorDict memory map [N, T] (tensordict's ``memmap`` layout:
                                ``meta.json`` + one ``<key>.memmap`` raw file per leaf, nested keys
                                in sub-folders) of all N trials, ordered by task id

Row ``n`` is one whole trial of ``T = episodes_per_trial · horizon`` steps (TorchRL's rollout keys:
``observation``, ``action``, ``("next", "reward")``, ``("next", "observation")``,
``("next", "final_observation")``, ``("next", "done")``, ``inner_done``, ``episode``, ...) plus
``task`` (the task's parameters, ``[N, T, task_dim]``) and ``task_id`` (``[N, T]``); the trials of task
``k`` are the contiguous rows ``manifest["tasks"][k]["offset"] : offset + trials``. Loading maps the
files privately (copy-on-write: nothing written to a loaded dataset reaches the disk) and wraps them in
a :class:`~torchrl.data.TensorStorage`, so :meth:`TrialDataset.replay_buffer` samples whole trials
without reading the dataset into memory.

Writing is atomic and resumable. :class:`DatasetWriter` builds the dataset in ``<path>.partial/``:
every :meth:`~DatasetWriter.add_trials` call writes one chunk (a temporary folder, fsynced, renamed into
place) and then commits it in ``journal.json`` (itself replaced atomically); a chunk that is not in the
journal does not exist. :meth:`~DatasetWriter.finalize` consolidates the chunks into ``trials/``,
writes the manifest and renames ``<path>.partial`` onto ``<path>``: a dataset is complete or absent,
and a writer killed at any point resumes (``resume=True``) with exactly the committed trials. With
``first_trial=`` (the index of the batch's first trial within its task) ``add_trials`` is idempotent,
so a collection loop that replays its last batch after a crash neither loses nor duplicates trials.

Examples:
    >>> import tempfile, torch
    >>> from tensordict import TensorDict
    >>> def trials(n, T=4):
    ...     done = torch.zeros(n, T, 1, dtype=torch.bool); done[:, -1] = True
    ...     return TensorDict({"observation": torch.randn(n, T, 2), "action": torch.randn(n, T, 2),
    ...                        "next": {"observation": torch.randn(n, T, 2), "reward": torch.randn(n, T, 1),
    ...                                 "done": done}}, batch_size=[n, T])
    >>> root = tempfile.mkdtemp()
    >>> w = DatasetWriter(f"{root}/ds", env={"id": "toy", "horizon": 2, "episodes_per_trial": 2},
    ...                   agent={"name": "random"})
    >>> w.add_trials(0, [0.5], trials(3)); w.add_trials(1, [1.5], trials(2))
    >>> ds = w.finalize()
    >>> ds = load_dataset(f"{root}/ds", expect_env={"id": "toy"})
    >>> ds.num_trials, ds.trial_length, ds.num_transitions, ds.task_ids
    (5, 4, 20, [0, 1])
    >>> ds.trials(1)["task"][0, 0].tolist()
    [1.5]
    >>> ds.replay_buffer(batch_size=2).sample().batch_size
    torch.Size([2, 4])
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from tensordict import TensorDict, TensorDictBase

from brl_torchrl.results import write_bytes_atomic

__all__ = ["DATASET_FORMAT", "DATASET_VERSION", "DatasetWriter", "TrialDataset", "load_dataset",
           "env_metadata", "library_versions"]

log = logging.getLogger(__name__)

DATASET_FORMAT = "brl-trial-dataset"
DATASET_VERSION = 1
JOURNAL_FORMAT = "brl-trial-dataset-journal"
_COMPLETE = "DatasetWriter: the collection is complete (finalize() was interrupted); call finalize()"
MANIFEST = "manifest.json"
JOURNAL = "journal.json"
TRIALS = "trials"
CHUNKS = "chunks"
#: the env fields that identify the data's task distribution and trial structure (``expect_env=env``)
IDENTITY_FIELDS = ("id", "prior", "variant", "horizon", "episodes_per_trial", "observation_mode",
                   "action_encoding", "tasks", "model")
#: the ``settings`` that identify the data too (the reward the trials hold and where it is paid); the start
#: distribution is not one: BOReL collects from random starts and evaluates from the env's own
IDENTITY_SETTINGS = ("reward", "goal_radius", "sparse_inside")
_HASH_BLOCK = 1 << 22


# ------------------------------------------------------------------ helpers
def library_versions() -> dict[str, str]:
    """Versions of brl_torchrl, torch, torchrl and tensordict (recorded in every manifest)."""
    import tensordict
    import torchrl

    import brl_torchrl

    return {"brl_torchrl": brl_torchrl.__version__, "torch": torch.__version__,
            "torchrl": torchrl.__version__, "tensordict": tensordict.__version__}


def _jsonable(value: Any, what: str) -> Any:
    """``value`` as plain JSON data (tensors become lists); a clear error for what JSON cannot hold."""
    if isinstance(value, torch.Tensor):
        return value.tolist()
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v, f"{what}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, f"{what}[{i}]") for i, v in enumerate(value)]
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{what}: {value!r} is not a finite number (the manifest is JSON)")
        return value
    raise TypeError(f"{what}: {type(value).__name__} cannot go into the JSON manifest; use plain "
                    f"numbers, strings, lists and dicts")


def env_metadata(env) -> dict[str, Any]:
    """The manifest's ``env`` entry for a brl env (or a ``TransformedEnv`` of one), by duck typing:
    ``id`` (the class), ``prior`` (the task distribution's name), ``horizon``, ``episodes_per_trial``,
    the observation / action encodings where they exist, ``tasks`` and ``model`` (digests of a fixed task
    list's values and of a MuJoCo model file), and ``settings`` (reward kind, goal radius, start
    distribution, ...; :data:`IDENTITY_SETTINGS` of them identify the data, the start does not)."""
    base = getattr(env, "base_env", env)
    meta: dict[str, Any] = {"id": type(base).__name__}
    if getattr(base, "prior", None) is not None and hasattr(base.prior, "name"):
        meta["prior"] = base.prior.name
        meta["num_states"] = int(base.num_states)
        meta["num_actions"] = int(base.num_actions)
    elif getattr(base, "task", None) is not None and hasattr(base.task, "name"):
        task = base.task
        meta["prior"] = task.name + "".join(f",{p}={getattr(task, p):g}" for p in task.parameters)
    elif getattr(base, "variant", None) is not None:
        goals = "U[0,pi]" if base.goal_list is None else f"{base.goal_list.shape[0]} goals,{base.split}"
        meta["prior"] = f"semicircle({goals})"
        meta["variant"] = base.variant
    for attr in ("horizon", "episodes_per_trial", "observation_mode", "action_encoding"):
        if getattr(base, attr, None) is not None:
            meta[attr] = getattr(base, attr)
    tasks = getattr(base, "goal_list", None)
    tasks = getattr(base, "task_list", None) if tasks is None else tasks
    if isinstance(tasks, torch.Tensor):  # a fixed task list: its values, not only its size
        meta["tasks"] = _digest(tasks.detach().to("cpu", torch.float32).contiguous().numpy().tobytes())
    model = getattr(getattr(base, "task", None), "model_file", None)
    if callable(model):
        meta["model"] = _digest(Path(model()).read_bytes())
    settings = {}
    for attr, name in (("reward_kind", "reward"), ("start", "start"), ("goal_radius", "goal_radius"),
                       ("sparse_inside", "sparse_inside")):
        if getattr(base, attr, None) is not None:
            settings[name] = getattr(base, attr)
    if settings:
        meta["settings"] = settings
    return _jsonable(meta, "env")


def _digest(data: bytes) -> str:
    return "sha256:" + hashlib.sha256(data).hexdigest()[:16]


def _key_str(key) -> str:
    return ".".join(key) if isinstance(key, tuple) else key


def _leaf_file(prefix: Path, key) -> Path:
    key = key if isinstance(key, tuple) else (key,)
    return prefix.joinpath(*key[:-1], f"{key[-1]}.memmap")


def _schema_of(td: TensorDictBase) -> list[dict]:
    out = []
    for key in sorted(td.keys(include_nested=True, leaves_only=True), key=_key_str):
        value = td.get(key)
        if not isinstance(value, torch.Tensor):
            raise TypeError(f"trials: entry {_key_str(key)!r} is a {type(value).__name__}; a dataset stores "
                            f"tensors only")
        k = list(key) if isinstance(key, tuple) else [key]
        out.append({"key": k, "dtype": str(value.dtype).removeprefix("torch."),
                    "shape": list(value.shape[td.batch_dims:])})
    return out


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(_HASH_BLOCK):
            h.update(block)
    return h.hexdigest()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _files_of(folder: Path, root: Path) -> dict[str, dict]:
    """``{relative path: {"bytes", "sha256"}}`` of every file under ``folder``, each fsynced first."""
    files = {}
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        with open(path, "rb+") as f:
            os.fsync(f.fileno())
        files[path.relative_to(root).as_posix()] = {"bytes": path.stat().st_size, "sha256": _sha256(path)}
    for sub in sorted({p.parent for p in folder.rglob("*")} | {folder}):
        _fsync_dir(sub)
    return files


def _check_files(files: Mapping[str, Mapping], root: Path, what: str, verify: bool) -> None:
    """Every listed file exists with its size (and, with ``verify``, its sha256): else a ValueError
    naming the file."""
    for rel, entry in files.items():
        path = root / rel
        if not path.is_file():
            raise ValueError(f"{what}: file {str(path)!r} is missing (listed in the manifest)")
        size = path.stat().st_size
        if size != entry["bytes"]:
            raise ValueError(f"{what}: file {str(path)!r} has {size} bytes, the manifest says {entry['bytes']} "
                             f"(truncated or damaged)")
        if verify and _sha256(path) != entry["sha256"]:
            raise ValueError(f"{what}: checksum mismatch in file {str(path)!r} (its sha256 differs from the "
                             f"manifest's): the file is damaged")


_DTYPES = {name: getattr(torch, name) for name in (
    "float16", "bfloat16", "float32", "float64", "uint8", "int8", "int16", "int32", "int64", "bool")}


def _map_leaves(prefix: Path, schema: Sequence[Mapping], batch: Sequence[int], what: str) -> TensorDict:
    """The memory map under ``prefix`` as a TensorDict, each leaf mapped copy-on-write
    (``torch.from_file(shared=False)``: pages load on demand, writes never reach the file)."""
    out = TensorDict(batch_size=list(batch))
    for entry in schema:
        dtype = _DTYPES.get(entry["dtype"])
        if dtype is None:
            raise ValueError(f"{what}: schema entry {'.'.join(entry['key'])!r} has unsupported dtype "
                             f"{entry['dtype']!r}")
        shape = [*batch, *entry["shape"]]
        numel = math.prod(shape)
        path = _leaf_file(prefix, tuple(entry["key"]))
        if numel == 0:
            value = torch.empty(shape, dtype=dtype)
        else:
            value = torch.from_file(str(path), shared=False, size=numel, dtype=dtype).view(shape)
        out.set(tuple(entry["key"]), value)
    return out


def _read_json(path: Path, what: str) -> dict:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{what}: file {str(path)!r} is missing") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{what}: file {str(path)!r} is not valid JSON (truncated or damaged: {err})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{what}: file {str(path)!r} does not hold a JSON object")
    return data


def _write_json(path: Path, data: Mapping) -> None:
    write_bytes_atomic(path, (json.dumps(data, indent=1, sort_keys=False) + "\n").encode())
    _fsync_dir(path.parent)


def _partial_of(path: Path) -> Path:
    return path.with_name(path.name + ".partial")


def _task_vector(task, what: str) -> list[float]:
    t = torch.as_tensor(task, dtype=torch.float64).reshape(-1)
    if t.numel() == 0 or not bool(torch.isfinite(t).all()):
        raise ValueError(f"{what}: the task parameters must be a non-empty vector of finite numbers, got {task!r}")
    return [float(x) for x in t.tolist()]


# ------------------------------------------------------------------ the dataset
class TrialDataset:
    """A loaded (finalized, verified) dataset of whole trials; see the module docstring.

    Attributes:
        path: the dataset directory.
        manifest: its parsed manifest.
        data: all trials, a memory-mapped TensorDict ``[N, T]``.
        task_ids: the task ids in row order.
        tasks: ``[num_tasks, task_dim]`` float32 task parameters (row ``k`` is task ``task_ids[k]``).
    """

    def __init__(self, path: Path, manifest: dict, data: TensorDict):
        self.path = path
        self.manifest = manifest
        self.data = data
        entries = manifest["tasks"]
        self.task_ids = [int(e["id"]) for e in entries]
        self._entry = {int(e["id"]): e for e in entries}
        self.tasks = torch.tensor([e["task"] for e in entries], dtype=torch.float32)

    # sizes
    @property
    def num_trials(self) -> int:
        return int(self.manifest["num_trials"])

    @property
    def trial_length(self) -> int:
        return int(self.manifest["trial_length"])

    @property
    def num_transitions(self) -> int:
        return int(self.manifest["num_transitions"])

    @property
    def env(self) -> dict:
        return self.manifest["env"]

    @property
    def agent(self) -> dict:
        return self.manifest["agent"]

    def __len__(self) -> int:
        return self.num_trials

    def _get_entry(self, task_id: int) -> dict:
        if task_id not in self._entry:
            raise KeyError(f"dataset {str(self.path)!r} has no task {task_id!r}; its task ids are "
                           f"{self.task_ids[:10]}{' ...' if len(self.task_ids) > 10 else ''}")
        return self._entry[task_id]

    def task_slice(self, task_id: int) -> slice:
        """The rows of task ``task_id``'s trials in :attr:`data`."""
        e = self._get_entry(task_id)
        return slice(int(e["offset"]), int(e["offset"]) + int(e["trials"]))

    def task_parameters(self, task_id: int) -> torch.Tensor:
        return torch.tensor(self._get_entry(task_id)["task"], dtype=torch.float32)

    def trials(self, task_id: int) -> TensorDict:
        """Task ``task_id``'s trials ``[n, T]`` (a memory-mapped view, not a copy)."""
        return self.data[self.task_slice(task_id)]

    def storage(self, task_id: int | None = None):
        """A :class:`~torchrl.data.TensorStorage` of whole trials (one element = one trial ``[T]``) over
        the memory map: all trials, or task ``task_id``'s."""
        from torchrl.data import TensorStorage

        return TensorStorage(self.data if task_id is None else self.trials(task_id))

    def replay_buffer(self, batch_size: int | None = None, *, task_id: int | None = None, transform=None,
                      sampler=None, **kwargs):
        """A :class:`~torchrl.data.TensorDictReplayBuffer` sampling whole trials ``[batch_size, T]`` from
        :meth:`storage` (``RandomSampler`` by default); ``transform``: e.g. a
        :class:`~brl_torchrl.data.RewardRelabel` or :class:`~brl_torchrl.data.StateRelabel`."""
        from torchrl.data import RandomSampler, TensorDictReplayBuffer

        return TensorDictReplayBuffer(storage=self.storage(task_id), sampler=sampler or RandomSampler(),
                                      batch_size=batch_size, transform=transform, **kwargs)

    def __repr__(self) -> str:
        return (f"TrialDataset({str(self.path)!r}, env={self.env.get('id')!r}, tasks={len(self.task_ids)}, "
                f"trials={self.num_trials}, T={self.trial_length})")


def _check_expect(manifest: dict, expect: Mapping, what: str) -> None:
    """Every ``field`` of ``expect`` (``"settings.reward"``: a field of the ``settings`` entry) as in the
    manifest's ``env``."""
    for field, expected in expect.items():
        env = manifest.get("env", {})
        *parents, name = field.split(".")
        for parent in parents:
            env = env.get(parent, {})
        if name not in env:
            raise ValueError(f"{what}: field env.{field} is absent; expected {expected!r}")
        if env[name] != _jsonable(expected, field):
            raise ValueError(f"{what}: field env.{field} is {env[name]!r}, expected {expected!r} (the dataset "
                             f"comes from another env or task distribution)")


def _check_task_entries(tasks, T, what: str) -> None:
    """The manifest's ``tasks``: one entry per task, with distinct ids, whose rows follow each other
    (``offset`` the sum of the earlier entries' ``trials``), as :meth:`DatasetWriter.finalize` writes them:
    an edited entry would otherwise select another task's rows."""
    if not isinstance(tasks, list):
        raise ValueError(f"{what}: field tasks must be a list of task entries, got {type(tasks).__name__}")
    offset, ids = 0, set()
    for k, e in enumerate(tasks):
        for field in ("id", "task", "trials", "offset", "transitions"):
            if not isinstance(e, Mapping) or field not in e:
                raise ValueError(f"{what}: field tasks[{k}].{field} is missing")
        for field in ("id", "trials", "offset", "transitions"):
            if isinstance(e[field], bool) or not isinstance(e[field], int) or e[field] < 0:
                raise ValueError(f"{what}: field tasks[{k}].{field} must be an integer >= 0, got {e[field]!r}")
        if e["id"] in ids:
            raise ValueError(f"{what}: field tasks[{k}].id {e['id']} appears twice")
        ids.add(e["id"])
        if e["offset"] != offset:
            raise ValueError(f"{what}: field tasks[{k}].offset is {e['offset']}, expected {offset} (the rows of "
                             f"the tasks before it)")
        if e["transitions"] != e["trials"] * T:
            raise ValueError(f"{what}: field tasks[{k}].transitions is {e['transitions']}, expected "
                             f"{e['trials']} trials x {T} steps")
        offset += e["trials"]


def load_dataset(path, *, expect_env: Mapping | Any = None, expect_agent: Mapping | None = None,
                 verify: bool = True) -> TrialDataset:
    """Open the dataset at ``path`` after checking it (every error is a ``ValueError`` naming the file
    and the field):

    * it is finalized (``<path>.partial`` alone means an unfinished collection) and its manifest is a
      readable manifest of a supported format version;
    * every data file exists with its recorded size (truncation) and, with ``verify`` (default), its
      sha256 (corruption);
    * ``expect_env``: a dict of ``env`` fields the manifest must hold (e.g. ``{"id": "PointRobotEnv",
      "prior": ...}``; ``"settings.reward"`` for a setting), or an env, whose :func:`env_metadata`
      :data:`IDENTITY_FIELDS` and :data:`IDENTITY_SETTINGS` must match;
      ``expect_agent``: the same for the ``agent`` entry.
    """
    path = Path(path)
    what = f"dataset {str(path)!r}"
    if not path.is_dir():
        partial = _partial_of(path)
        if partial.is_dir():
            raise ValueError(f"{what} is not finalized: only the unfinished collection {str(partial)!r} exists; "
                             f"resume it with DatasetWriter(..., resume=True) and call finalize()")
        raise ValueError(f"{what}: no such dataset directory")
    mpath = path / MANIFEST
    manifest = _read_json(mpath, what)
    mwhat = f"manifest {str(mpath)!r}"
    if manifest.get("format") != DATASET_FORMAT:
        raise ValueError(f"{mwhat}: field format is {manifest.get('format')!r}, expected {DATASET_FORMAT!r}")
    version = manifest.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= DATASET_VERSION:
        raise ValueError(f"{mwhat}: field version is {version!r}; this code reads versions 1..{DATASET_VERSION}")
    for field in ("env", "agent", "tasks", "schema", "files", "num_trials", "trial_length", "num_transitions"):
        if field not in manifest:
            raise ValueError(f"{mwhat}: field {field} is missing")
    N, T = manifest["num_trials"], manifest["trial_length"]
    _check_task_entries(manifest["tasks"], T, mwhat)
    counted = sum(int(e["trials"]) for e in manifest["tasks"])
    if counted != N or manifest["num_transitions"] != N * T:
        raise ValueError(f"{mwhat}: field num_trials/num_transitions ({N}/{manifest['num_transitions']}) "
                         f"disagrees with the tasks' trial counts ({counted} trials of {T} steps)")
    if expect_env is not None:
        if not isinstance(expect_env, Mapping):
            meta = env_metadata(expect_env)
            settings = meta.get("settings", {})
            expect_env = {k: meta[k] for k in IDENTITY_FIELDS if k in meta}
            expect_env.update({f"settings.{k}": settings[k] for k in IDENTITY_SETTINGS if k in settings})
        _check_expect(manifest, expect_env, mwhat)
    if expect_agent is not None:
        agent = manifest["agent"]
        for field, expected in expect_agent.items():
            if agent.get(field) != _jsonable(expected, field):
                raise ValueError(f"{mwhat}: field agent.{field} is {agent.get(field)!r}, expected {expected!r}")
    _check_files(manifest["files"], path, what, verify)
    for entry in manifest["schema"]:
        f = _leaf_file(path / TRIALS, tuple(entry["key"])).relative_to(path).as_posix()
        if f not in manifest["files"]:
            raise ValueError(f"{mwhat}: field schema lists {'.'.join(entry['key'])!r} but field files has no "
                             f"{f!r}")
        itemsize = torch.empty((), dtype=_DTYPES.get(entry["dtype"], torch.uint8)).element_size()
        expected = N * T * math.prod(entry["shape"]) * itemsize
        if manifest["files"][f]["bytes"] != expected:
            raise ValueError(f"{mwhat}: file {f!r} holds {manifest['files'][f]['bytes']} bytes but its schema "
                             f"entry needs {expected}")
    data = _map_leaves(path / TRIALS, manifest["schema"], [N, T], mwhat)
    _check_task_rows(manifest["tasks"], data, mwhat)
    data.lock_()
    return TrialDataset(path, manifest, data)


def _check_task_rows(entries, data, what: str) -> None:
    """Each task entry's rows hold its own parameters and id (an edited entry would give relabelling and the
    task batches another task's parameters): the first step of each of its trials is read."""
    task, task_id = data.get("task", None), data.get("task_id", None)
    for k, e in enumerate(entries):
        rows = slice(int(e["offset"]), int(e["offset"]) + int(e["trials"]))
        if task is not None:
            want = torch.tensor(e["task"], dtype=torch.float32).reshape(-1)
            got = task[rows, 0].float().reshape(int(e["trials"]), -1)
            if got.shape[-1] != want.numel() or not torch.allclose(got, want.expand_as(got)):
                raise ValueError(f"{what}: field tasks[{k}].task {e['task']} differs from the 'task' of its rows "
                                 f"({got[0].tolist()} at row {rows.start})")
        if task_id is not None and bool((task_id[rows, 0] != int(e["id"])).any()):
            raise ValueError(f"{what}: field tasks[{k}].id {e['id']} differs from the 'task_id' of its rows "
                             f"({int(task_id[rows.start, 0])} at row {rows.start})")


# ------------------------------------------------------------------ the writer
class DatasetWriter:
    """Writes a dataset of whole trials, per task, durably and resumably (see the module docstring).

    Args:
        path: the dataset directory to create (it must not exist; work happens in ``<path>.partial``).
        env: the manifest's ``env`` entry (JSON data; :func:`env_metadata` builds it from an env). It
            needs ``horizon`` and ``episodes_per_trial``.
        agent: the collecting agent's name and settings (JSON data, e.g. ``{"name": "SAC", "layers":
            [32, 32], "gamma": 0.9, "alpha": 0.01}``).
        resume: continue an unfinished collection in ``<path>.partial`` (its ``env`` and ``agent`` must
            equal these); without one, start afresh. With ``resume=False`` an existing ``.partial`` is
            refused.

    ``add_trials(task_id, task, trials, first_trial=None)`` appends one durable chunk; ``num_trials(task_id)``
    says how many trials of a task are committed (where a resumed collection continues);
    ``finalize()`` publishes the dataset and returns it loaded.
    """

    def __init__(self, path, env: Mapping, agent: Mapping, *, resume: bool = False):
        self.path = Path(path)
        self.partial = _partial_of(self.path)
        self.env = _jsonable(dict(env), "env")
        self.agent = _jsonable(dict(agent), "agent")
        for field in ("horizon", "episodes_per_trial"):
            v = self.env.get(field)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"DatasetWriter: env field {field} must be a positive integer, got {v!r}")
        if self.path.exists():
            raise ValueError(f"DatasetWriter: {str(self.path)!r} already exists; a dataset is written once "
                             f"(delete it or choose another path)")
        self._journal_path = self.partial / JOURNAL
        if self.partial.exists():
            if not resume:
                raise ValueError(f"DatasetWriter: an unfinished collection exists at {str(self.partial)!r}; pass "
                                 f"resume=True to continue it, or delete it")
            self._open_existing()
        else:
            (self.partial / CHUNKS).mkdir(parents=True)
            self.journal = {"format": JOURNAL_FORMAT, "version": DATASET_VERSION, "env": self.env,
                            "agent": self.agent, "trial_length": None, "schema": None, "tasks": {}}
            _write_json(self._journal_path, self.journal)
            _fsync_dir(self.partial.parent)

    # -------------------------------------------------------------- resume
    def _open_existing(self) -> None:
        what = f"unfinished dataset {str(self.partial)!r}"
        if (self.partial / MANIFEST).is_file() and not self._journal_path.exists():
            # crashed between the manifest and the rename: the data are complete, finalize() publishes
            shutil.rmtree(self.partial / CHUNKS, ignore_errors=True)
            self.journal = None
            return
        self.journal = _read_json(self._journal_path, what)
        if self.journal.get("format") != JOURNAL_FORMAT:
            raise ValueError(f"{what}: journal {str(self._journal_path)!r} field format is "
                             f"{self.journal.get('format')!r}, expected {JOURNAL_FORMAT!r}")
        for field, mine in (("env", self.env), ("agent", self.agent)):
            theirs = self.journal.get(field)
            if theirs != mine:
                diff = sorted(k for k in set(theirs or {}) | set(mine) if (theirs or {}).get(k) != mine.get(k))
                raise ValueError(f"{what}: journal field {field} differs from this writer's in {diff} "
                                 f"(journal: {[(theirs or {}).get(k) for k in diff]}, given: "
                                 f"{[mine.get(k) for k in diff]}); resume with the same env and agent")
        # chunks not committed in the journal (a crash between writing and committing) do not exist
        committed = {c["dir"] for t in self.journal["tasks"].values() for c in t["chunks"]}
        chunk_root = self.partial / CHUNKS
        for task_dir in sorted(chunk_root.iterdir()) if chunk_root.exists() else []:
            for d in sorted(task_dir.iterdir()):
                if d.relative_to(self.partial).as_posix() not in committed:
                    log.info("discarding uncommitted chunk %s", d)
                    shutil.rmtree(d) if d.is_dir() else d.unlink()
        for stale in self.partial.glob(".*tmp*"):
            shutil.rmtree(stale) if stale.is_dir() else stale.unlink()
        if (self.partial / TRIALS).exists():  # an interrupted finalize: redo it from the chunks
            shutil.rmtree(self.partial / TRIALS)
        for t in self.journal["tasks"].values():
            for c in t["chunks"]:
                _check_files(c["files"], self.partial, what, verify=False)

    # -------------------------------------------------------------- writing
    def num_trials(self, task_id: int) -> int:
        """Committed trials of task ``task_id`` (0 for a task not seen yet)."""
        if self.journal is None:
            raise ValueError(_COMPLETE)
        t = self.journal["tasks"].get(str(int(task_id)))
        return 0 if t is None else sum(c["trials"] for c in t["chunks"])

    @property
    def complete(self) -> bool:
        """True when a resumed collection had already written its manifest (only ``finalize()`` is left)."""
        return self.journal is None

    def progress(self) -> dict[int, int]:
        """``{task_id: committed trials}``."""
        if self.journal is None:
            raise ValueError(_COMPLETE)
        return {int(k): self.num_trials(int(k)) for k in self.journal["tasks"]}

    def committed_trials(self, task_id: int) -> TensorDict | None:
        """The committed trials of task ``task_id`` ``[n, T]`` in the order they were added, as stored (with
        ``task`` / ``task_id``), read from the chunks (``None`` when there are none): what a resumed
        collection reloads into its agent's replay buffer."""
        if self.journal is None:
            raise ValueError(_COMPLETE)
        entry = self.journal["tasks"].get(str(int(task_id)))
        if entry is None or not entry["chunks"]:
            return None
        what = f"unfinished dataset {str(self.partial)!r}"
        T, schema = self.journal["trial_length"], self.journal["schema"]
        parts = [_map_leaves(self.partial / c["dir"], schema, [c["trials"], T], what) for c in entry["chunks"]]
        return torch.cat([p.clone() for p in parts], 0)

    def _prepare(self, task_id: int, task: list[float], trials: TensorDictBase) -> TensorDictBase:
        what = f"add_trials(task {task_id})"
        if not isinstance(trials, TensorDictBase) or trials.batch_dims != 2:
            raise ValueError(f"{what}: trials must be a TensorDict of whole trials [n, T], got "
                             f"{type(trials).__name__} with batch size {tuple(getattr(trials, 'batch_size', ()))}")
        n, T = trials.batch_size
        expected_T = self.env["horizon"] * self.env["episodes_per_trial"]
        if T != expected_T:
            raise ValueError(f"{what}: trials have {T} steps; the env's horizon × episodes_per_trial is "
                             f"{self.env['horizon']} × {self.env['episodes_per_trial']} = {expected_T}")
        done = trials.get(("next", "done"), None)
        if done is not None:
            done = done.reshape(n, T, -1).any(-1)
            if not bool(done[:, -1].all()) or bool(done[:, :-1].any()):
                raise ValueError(f"{what}: trials must be whole trials: ('next', 'done') must be True at the last "
                                 f"step only (is a row several trials, or a cut trial?)")
        trials = trials.to("cpu").clone(recurse=True)
        task_t = torch.tensor(task, dtype=torch.float32)
        # an env's own "task" entry (expose_task) must agree; its root value at t = 0 may still be the
        # previous trial's (set_tasks after a reset shows from the next step on), so ("next", "task") is read
        seen = trials.get(("next", "task"), None)
        seen = seen if seen is not None else trials.get("task", None)
        if seen is not None and (seen.shape[2:] != task_t.shape or not torch.allclose(
                seen.float(), task_t.expand(n, T, -1))):
            raise ValueError(f"{what}: the trials' 'task' entry differs from the task parameters given ({task})")
        trials.set("task", task_t.expand(n, T, -1).clone())
        trials.set("task_id", torch.full((n, T), task_id, dtype=torch.int64))
        schema = _schema_of(trials)
        if self.journal["schema"] is None:
            self.journal["schema"], self.journal["trial_length"] = schema, T
        elif schema != self.journal["schema"]:
            mine = {".".join(e["key"]): (e["dtype"], e["shape"]) for e in self.journal["schema"]}
            theirs = {".".join(e["key"]): (e["dtype"], e["shape"]) for e in schema}
            bad = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
            raise ValueError(f"{what}: entries {bad} differ from the dataset's (dtype, shape): dataset "
                             f"{[mine.get(k) for k in bad]}, given {[theirs.get(k) for k in bad]}")
        return trials

    def add_trials(self, task_id: int, task, trials: TensorDictBase, *, first_trial: int | None = None) -> None:
        """Append ``trials`` ``[n, T]`` (whole trials) of task ``task_id`` with parameters ``task`` as one
        durable chunk. ``first_trial``: the index (within the task) of ``trials[0]``; trials already
        committed are skipped and a gap (``first_trial > num_trials(task_id)``) is refused, so replaying a
        batch after a crash is safe."""
        if isinstance(task_id, bool) or not isinstance(task_id, int) or task_id < 0:
            raise ValueError(f"add_trials: task_id must be an integer >= 0, got {task_id!r}")
        if self.journal is None:
            raise ValueError(_COMPLETE)
        task = _task_vector(task, f"add_trials(task {task_id})")
        entry = self.journal["tasks"].get(str(task_id))
        if entry is not None and entry["task"] != task:
            raise ValueError(f"add_trials: task {task_id} was recorded with parameters {entry['task']}, "
                             f"got {task}")
        have = self.num_trials(task_id)
        if first_trial is not None:
            if isinstance(first_trial, bool) or not isinstance(first_trial, int) or first_trial < 0:
                raise ValueError(f"add_trials: first_trial must be an integer >= 0, got {first_trial!r}")
            if first_trial > have:
                raise ValueError(f"add_trials: task {task_id} has {have} committed trials; "
                                 f"first_trial={first_trial} would leave a gap (trials {have}..{first_trial - 1} "
                                 f"are missing)")
            skip = have - first_trial
            if skip >= trials.batch_size[0]:
                return
            trials = trials[skip:]
        schema_before = self.journal["schema"], self.journal["trial_length"]
        try:
            trials = self._prepare(task_id, task, trials)
        except BaseException:
            self.journal["schema"], self.journal["trial_length"] = schema_before
            raise
        task_dir = self.partial / CHUNKS / f"task_{task_id:06d}"
        task_dir.mkdir(parents=True, exist_ok=True)
        index = 0 if entry is None else len(entry["chunks"])
        final = task_dir / f"{index:06d}"
        if final.exists():  # an uncommitted leftover of this process (e.g. after an exception)
            shutil.rmtree(final)
        tmp = Path(tempfile.mkdtemp(dir=self.partial, prefix=".chunk-tmp-"))
        try:
            trials.memmap(tmp / "td", num_threads=0)
            files = _files_of(tmp / "td", tmp / "td")
            os.replace(tmp / "td", final)
            _fsync_dir(task_dir)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        rel = final.relative_to(self.partial).as_posix()
        chunk = {"dir": rel, "trials": int(trials.batch_size[0]),
                 "files": {f"{rel}/{k}": v for k, v in files.items()}}
        journal = json.loads(json.dumps(self.journal))
        journal["tasks"].setdefault(str(task_id), {"task": task, "chunks": []})["chunks"].append(chunk)
        self._commit(journal)

    def _commit(self, journal: dict) -> None:
        _write_json(self._journal_path, journal)
        self.journal = journal

    # -------------------------------------------------------------- publishing
    def finalize(self, *, verify: bool = True) -> TrialDataset:
        """Consolidate the committed chunks (checked against their checksums with ``verify``) into one
        memory map ordered by task id, write the manifest, and rename ``<path>.partial`` onto ``<path>``;
        returns the dataset, loaded."""
        if self.journal is not None:
            self._consolidate(verify)
        os.replace(self.partial, self.path)
        _fsync_dir(self.path.parent)
        return load_dataset(self.path, verify=False)

    def _consolidate(self, verify: bool) -> None:
        j = self.journal
        what = f"unfinished dataset {str(self.partial)!r}"
        tasks = sorted((int(k), v) for k, v in j["tasks"].items() if sum(c["trials"] for c in v["chunks"]))
        if not tasks:
            raise ValueError(f"DatasetWriter.finalize: {what} holds no trials")
        T, schema = j["trial_length"], j["schema"]
        N = sum(c["trials"] for _, v in tasks for c in v["chunks"])
        out_dir = self.partial / TRIALS
        if out_dir.exists():
            shutil.rmtree(out_dir)
        first = tasks[0][1]["chunks"][0]
        template = _map_leaves(self.partial / first["dir"], schema, [first["trials"], T], what)
        out = template[:1].expand(N, T).memmap_like(out_dir, num_threads=0)
        entries, offset = [], 0
        for task_id, v in tasks:
            start = offset
            for c in v["chunks"]:
                _check_files(c["files"], self.partial, what, verify)
                chunk = _map_leaves(self.partial / c["dir"], schema, [c["trials"], T], what)
                out[offset:offset + c["trials"]] = chunk
                offset += c["trials"]
            entries.append({"id": task_id, "task": v["task"], "trials": offset - start, "offset": start,
                            "transitions": (offset - start) * T})
        del out
        files = _files_of(out_dir, self.partial)
        manifest = {"format": DATASET_FORMAT, "version": DATASET_VERSION,
                    "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                    "env": j["env"], "agent": j["agent"], "trial_length": T, "num_trials": N,
                    "num_transitions": N * T, "tasks": entries, "schema": schema, "files": files,
                    "versions": library_versions()}
        _write_json(self.partial / MANIFEST, manifest)
        # the manifest is complete: the chunks and the journal go (a crash from here on resumes by renaming)
        self._journal_path.unlink()
        shutil.rmtree(self.partial / CHUNKS)
        self.journal = None
