"""What is believed: MDPs, features, demonstrations, the soft-Bellman likelihood."""

from .environment import Environment
from .errors import InputError
from .hierarchical import demo_log_likelihoods, hierarchical_irl
from .io import load_demos, load_label_names, load_mdp, save_demos, save_mdp
from .mdp import Demonstrations, Features, TabularMDP
from .mixture import (
    bayesian_irl,
    check_problem,
    cluster_log_likelihoods,
    cluster_responsibilities,
    dp_mixture_irl,
    log_stick_breaking,
    mixture_irl,
    mixture_log_likelihood,
)
from .names import arviz_names
from .planning import OptimalSolution, greedy_policy, value_iteration
from .sampling import sample_demonstrations
from .soft_bellman import SoftSolution, log_likelihood, log_policy, soft_value_iteration
from .trajectory import Scene, TrajectoryModel, trajectory_features
from .trajectory_io import TrajectoryData, load_trajectories, save_trajectories
from .visitation import expected_return, feature_expectations, state_action_visitation

__all__ = [
    "demo_log_likelihoods",
    "hierarchical_irl",
    "InputError",
    "TabularMDP",
    "Features",
    "Demonstrations",
    "load_mdp",
    "save_mdp",
    "load_demos",
    "load_label_names",
    "save_demos",
    "SoftSolution",
    "soft_value_iteration",
    "log_policy",
    "log_likelihood",
    "state_action_visitation",
    "expected_return",
    "feature_expectations",
    "OptimalSolution",
    "value_iteration",
    "greedy_policy",
    "sample_demonstrations",
    "Environment",
    "bayesian_irl",
    "arviz_names",
    "mixture_irl",
    "dp_mixture_irl",
    "check_problem",
    "cluster_log_likelihoods",
    "cluster_responsibilities",
    "mixture_log_likelihood",
    "log_stick_breaking",
    "Scene",
    "TrajectoryModel",
    "trajectory_features",
    "TrajectoryData",
    "load_trajectories",
    "save_trajectories",
]
