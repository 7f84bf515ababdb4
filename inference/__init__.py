"""How it is fitted: MaxEnt, margin, EM, SVI, NUTS, actor-critic; diagnostics; prediction."""

from .actor_critic import ActorCriticConfig, make_train
from .base import Algorithm, IRLProblem, RunOutput, make_problem, run, static_partial
from .comparison import KFold, compare, kfold
from .em import EMConfig, EMInfo, EMState, em_algorithm, fit_em
from .evidence import PartitionEvidence, partition_evidence
from .margin import MarginConfig, fit_margin, margin
from .maxent import MaxEntConfig, fit_maxent, maxent
from .methods import METHODS, Method
from .metrics import (
    adjusted_rand_index,
    demos_log_likelihood,
    evd_per_cluster,
    expected_value_difference,
    match_clusters,
    normalized_mutual_info,
)
from .nuts import fit_nuts
from .planning_metric import score_predictions
from .posterior_tree import posterior_tree
from .refine import Refinement, refine_partition
from .relabel import relabel_draws
from .relent import fit_relent
from .results import IRLResult
from .sharding import demo_mesh, shard_problem
from .svi import fit_svi
from .trajectory_bayes import fit_trajectory_nuts
from .trajectory_maxent import fit_trajectory_maxent
from .trajectory_study import feature_set_study

__all__: list[str] = [
    "Algorithm",
    "IRLProblem",
    "RunOutput",
    "make_problem",
    "run",
    "static_partial",
    "METHODS",
    "Method",
    "IRLResult",
    "fit_maxent",
    "maxent",
    "MaxEntConfig",
    "fit_margin",
    "margin",
    "MarginConfig",
    "em_algorithm",
    "ActorCriticConfig",
    "make_train",
    "fit_em",
    "EMConfig",
    "EMState",
    "EMInfo",
    "partition_evidence",
    "PartitionEvidence",
    "refine_partition",
    "Refinement",
    "fit_svi",
    "shard_problem",
    "demo_mesh",
    "fit_nuts",
    "kfold",
    "KFold",
    "compare",
    "relabel_draws",
    "posterior_tree",
    "adjusted_rand_index",
    "normalized_mutual_info",
    "match_clusters",
    "expected_value_difference",
    "evd_per_cluster",
    "demos_log_likelihood",
    "fit_relent",
    "score_predictions",
    "fit_trajectory_maxent",
    "feature_set_study",
    "fit_trajectory_nuts",
]
