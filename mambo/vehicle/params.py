"""Physical parameters of the vehicle: the paper's nominal values plus the rotor layer.

The paper (Sec. II-B) gives m, g, I_x, I_y, I_z; it does not give the rotor geometry. Those
come from the MathWorks "Parrot Minidrone" Simulink model (``aerospace/parrot minidrone``,
file ``vehicleVars.m`` of the *Quadcopter Project* / *asbQuadcopter* example):

- arm length ``d = 0.0624`` m (rotor centre to body centre; rotors on the diagonals of the
  0.18 x 0.18 m frame);
- thrust coefficient ``C_t = 0.0107`` and rotor radius ``0.033`` m, with thrust
  T = C_t * rho * A * (omega r)^2;
- torque coefficient ``C_q = 7.8263e-4``, giving a yaw torque to thrust ratio of
  ``k_tau = C_q * r / C_t`` ~ 0.0024 m;
- a maximum thrust per rotor of about 0.33 N at full motor speed (the four rotors lift
  ~2.1x the 0.063 kg weight); we take ``T_max = 0.33`` N and ``T_min = 0``;
- motor time constant: not published; a first-order lag of ``tau_motor = 0.02`` s is a
  typical value for 8.5 mm coreless DC motors of this size class (optional, 0 disables it).

These parameters are data: :class:`VehicleParams` is frozen and every field can be
overridden from configuration (model uncertainty studies scale m, I and thrust).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields, replace

from mambo import paper
from mambo.errors import ConfigError


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """Rigid-body and rotor parameters (SI units)."""

    m: float = paper.m
    """Mass (kg)."""
    g: float = paper.g
    """Gravitational acceleration (m/s^2)."""
    I_x: float = paper.I_x
    """Inertia about body x (kg m^2)."""
    I_y: float = paper.I_y
    """Inertia about body y (kg m^2)."""
    I_z: float = paper.I_z
    """Inertia about body z (kg m^2)."""
    arm: float = 0.0624
    """Rotor arm length, centre to rotor hub (m); X configuration."""
    k_tau: float = 0.0024
    """Yaw reaction torque per newton of thrust (m): C_q r / C_t."""
    T_max: float = 0.33
    """Maximum thrust of one rotor (N)."""
    T_min: float = 0.0
    """Minimum thrust of one rotor (N); rotors cannot push downwards."""
    tau_motor: float = 0.02
    """First-order motor lag (s); 0 means instantaneous thrust."""
    drag: float = 0.03
    """Linear translational (rotor) drag coefficient (N s/m), body x/y; 0 disables."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or v != v:
                raise ConfigError(f"vehicle.{f.name}", f"must be a number, got {v!r}")
        for name in ("m", "g", "I_x", "I_y", "I_z", "arm", "T_max"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"vehicle.{name}", f"must be > 0, got {getattr(self, name)!r}")
        for name in ("k_tau", "T_min", "tau_motor", "drag"):
            if getattr(self, name) < 0:
                raise ConfigError(f"vehicle.{name}", f"must be >= 0, got {getattr(self, name)!r}")
        if self.T_min >= self.T_max:
            raise ConfigError("vehicle.T_min", "must be below vehicle.T_max")
        if 4 * self.T_max <= self.m * self.g:
            raise ConfigError("vehicle.T_max", "four rotors cannot lift the mass m*g")

    @property
    def hover_thrust(self) -> float:
        """U_coll^e = m g (N), the hover equilibrium input of Sec. II-B."""
        return self.m * self.g

    def scaled(self, *, mass: float = 1.0, inertia: float = 1.0, thrust: float = 1.0) -> VehicleParams:
        """Copy with mass, inertia and max-thrust scaled (model-uncertainty studies)."""
        return replace(
            self,
            m=self.m * mass,
            I_x=self.I_x * inertia,
            I_y=self.I_y * inertia,
            I_z=self.I_z * inertia,
            T_max=self.T_max * thrust,
        )

    @classmethod
    def from_dict(cls, data: Mapping[str, float], prefix: str = "vehicle") -> VehicleParams:
        """Build from a config mapping; unknown keys are an error naming the key."""
        known = {f.name for f in fields(cls)}
        for k in data:
            if k not in known:
                raise ConfigError(f"{prefix}.{k}", f"unknown key (known: {', '.join(sorted(known))})")
        return cls(**{k: float(v) if isinstance(v, int) else v for k, v in data.items()})


NOMINAL = VehicleParams()
"""The paper's nominal vehicle."""
