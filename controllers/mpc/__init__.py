"""The semantic MPC (de Vos et al.): formulations, problem cache, the policy.

Example:
    >>> from controllers.mpc import MPCConfig
    >>> MPCConfig().horizon.steps
    25
"""

from controllers.mpc.formulations import CompiledProblem, ProblemCache, ProblemShape
from controllers.mpc.params import MPCConfig
from controllers.mpc.semantic_mpc import SemanticMPC

__all__ = ["CompiledProblem", "MPCConfig", "ProblemCache", "ProblemShape", "SemanticMPC"]
