"""Robot parameters, defined once and read by the physics, the action spaces and the MPC.

The values are the paper's Table I (de Vos et al.), in SI units.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True)
class RobotParams:
    """Unicycle robot limits and footprint.

    Example:
        >>> RobotParams().v_max_mps
        1.0
    """

    v_min_mps: float = 0.0
    v_max_mps: float = 1.0
    a_min_mps2: float = -0.5
    a_max_mps2: float = 0.5
    omega_min_radps: float = -0.5
    omega_max_radps: float = 0.5
    footprint_radius_m: float = 0.3  # physical body in the simulation
    mpc_radius_m: float = 0.4  # r_v: the radius the MPC keeps clear (margin over the footprint)
    soft_radius_m: float = 0.45  # r_soft: enlarged radius of the soft constraints

    def __post_init__(self) -> None:
        checks = {
            "v_min_mps <= v_max_mps": self.v_min_mps <= self.v_max_mps,
            "a_min_mps2 < 0 < a_max_mps2": self.a_min_mps2 < 0.0 < self.a_max_mps2,
            "omega_min_radps < 0 < omega_max_radps": self.omega_min_radps
            < 0.0
            < self.omega_max_radps,
            "0 < footprint_radius_m <= mpc_radius_m <= soft_radius_m": 0.0
            < self.footprint_radius_m
            <= self.mpc_radius_m
            <= self.soft_radius_m,
        }
        failed = [name for name, ok in checks.items() if not ok]
        if failed:
            raise ValueError(f"RobotParams: violated {', '.join(failed)} in {self!r}")

    @property
    def action_low(self) -> tuple[float, float]:
        """Lower bounds of the action ``[a, omega]``."""
        return (self.a_min_mps2, self.omega_min_radps)

    @property
    def action_high(self) -> tuple[float, float]:
        """Upper bounds of the action ``[a, omega]``."""
        return (self.a_max_mps2, self.omega_max_radps)


@dataclass(frozen=True, kw_only=True)
class Timing:
    """Control and prediction timing (paper, Table I)."""

    control_period_s: float = 0.25  # MPC update frequency 4 Hz
    physics_substeps: int = 10  # fixed pymunk substeps per control period

    def __post_init__(self) -> None:
        if self.control_period_s <= 0.0:
            raise ValueError(f"Timing.control_period_s must be > 0, got {self.control_period_s}")
        if self.physics_substeps < 1:
            raise ValueError(f"Timing.physics_substeps must be >= 1, got {self.physics_substeps}")

    @property
    def substep_s(self) -> float:
        return self.control_period_s / self.physics_substeps
