"""Controllers for semnav: the policy protocol, coordination strategies, the semantic MPC.

Example:
    >>> from controllers import SemanticMPC, make_strategy
    >>> SemanticMPC(coordination="dynamic").formulation
    'fast'
"""

# controllers.learned registers the "learned" strategy (NumPy only: cheap to import).
from controllers import learned as _learned  # noqa: F401
from controllers.coordination import make_strategy, register_strategy
from controllers.mpc import MPCConfig, SemanticMPC
from controllers.policy import Policy, SB3Policy

__all__ = [
    "MPCConfig",
    "Policy",
    "SB3Policy",
    "SemanticMPC",
    "make_strategy",
    "register_strategy",
]
