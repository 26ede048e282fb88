"""MADDPG with a permutation-invariant critic, and the CoopNav students built on it."""

from coopnav_advisor.actors import Actor, gumbel_softmax_sample
from coopnav_advisor.maddpg.buffer import ReplayBuffer
from coopnav_advisor.maddpg.learner import METHODS, LearnerSettings, MADDPGLearner
from coopnav_advisor.maddpg.train import TrainConfig, train

__all__ = ["Actor", "gumbel_softmax_sample", "ReplayBuffer", "METHODS", "LearnerSettings",
           "MADDPGLearner", "TrainConfig", "train"]
