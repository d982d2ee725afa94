"""Offline meta-RL data (BOReL: Dorfman, Shenfeld & Tamar 2021): datasets of whole trials as
memory-mapped TorchRL storages with a manifest, and the reward / state relabelling replay-buffer
transforms."""
from .datasets import (DATASET_FORMAT, DATASET_VERSION, DatasetWriter, TrialDataset, env_metadata,
                       library_versions, load_dataset)
from .multitask import MultiTaskReplayBuffer
from .belief_reward import BELIEF_SOURCES, BeliefReward
from .relabel import RewardRelabel, StateRelabel, goal_reward_function, relabel_states

__all__ = ["DATASET_FORMAT", "DATASET_VERSION", "DatasetWriter", "TrialDataset", "load_dataset",
           "env_metadata", "library_versions", "RewardRelabel", "StateRelabel", "relabel_states",
           "goal_reward_function", "MultiTaskReplayBuffer", "BeliefReward", "BELIEF_SOURCES"]
