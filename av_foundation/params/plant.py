"""The plant's parameter set: which simulated vehicle the closed loop drives and its options
(:class:`PlantConfig`, config/plants/*.yaml)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from .checks import ParameterError, _check_ranges


PLANT_MODELS = ("linear", "pacejka", "cr-st", "cr-std", "cr-mb")
COMMONROAD_MODELS = ("cr-st", "cr-std", "cr-mb")
# CommonRoad vehicle parameter sets (Althoff & Wuersching, "CommonRoad: Vehicle Models", 2020)
COMMONROAD_SETS = {1: "Ford Escort", 2: "BMW 320i", 3: "VW Vanagon"}
COMMONROAD_SET_NAMES = {"ford_escort": 1, "bmw_320i": 2, "vw_vanagon": 3}
# Pacejka's simplified magic formula, typical lateral coefficients per surface: (friction D/Fz, C, E)
PACEJKA_SURFACES = {"dry": (1.0, 1.9, 0.97), "wet": (0.82, 2.3, 1.0), "snow": (0.3, 2.0, 1.0), "ice": (0.1, 2.0, 1.0)}

PLANT_RANGES = {
    "vehicle_set": (1, 3, "CommonRoad parameter set: 1 Ford Escort, 2 BMW 320i, 3 VW Vanagon"),
    "servo_tau": (0.0, 10.0, "steering servo time constant [s] (0 = no servo: the steering angle is the command; "
                             "the CommonRoad models need > 0)"),
    "servo_rate": (0.0, 100.0, "steering servo rate limit [rad/s] (0 = none; CommonRoad: also the model's own "
                               "steering-velocity limits)"),
    "delay": (0.0, 10.0, "actuation delay [s]: a command acts this long after it was given"),
    "substeps": (0, 10000, "RK4 substeps per 0.05 s (0 = the model's default; the compiled linear plant: per "
                           "integration step, as the plant node's substeps)"),
    "initial_steering": (-1.0, 1.0, "initial steering angle of a servo-driven plant [rad]"),
    "friction": (0.01, 3.0, "tyre friction: pacejka: peak coefficient, D = friction * axle load; cr-std, cr-mb: "
                            "multiplies the set's Pacejka friction coefficients p_dx1, p_dy1 (1 = the set's own); "
                            "linear and cr-st (linear tyres) have none: must stay 1"),
    "mass_scale": (0.1, 10.0, "multiplies the plant's mass (not its yaw inertia, tyres or geometry; the controller "
                              "keeps its own model); not for cr-mb"),
    "inertia_scale": (0.1, 10.0, "multiplies the plant's yaw moment of inertia Iz; not for cr-mb"),
    "cornering_scale": (0.1, 10.0, "multiplies the plant's cornering stiffness, both axles (bicycles: Cf, Cr; "
                                   "CommonRoad: the tyres' p_ky1)"),
    "pacejka_c": (0.1, 5.0, "pacejka: shape factor C"),
    "pacejka_e": (-10.0, 1.0, "pacejka: curvature factor E"),
    "pacejka_b_front": (0.0, 1000.0, "pacejka: stiffness factor B front [1/rad] (0 = cornering_front / (C D))"),
    "pacejka_b_rear": (0.0, 1000.0, "pacejka: stiffness factor B rear [1/rad] (0 = cornering_rear / (C D))"),
}


@dataclass(frozen=True)
class PlantConfig:
    """Which plant the closed loop drives, and its options (config/plants/*.yaml).

    ``model``: ``linear`` (the controller's own bicycle model with linear tyres), ``pacejka`` (the
    same bicycle with magic-formula tyres), ``cr-st`` / ``cr-std`` / ``cr-mb`` (the CommonRoad
    single-track, single-track drift and multi-body models, PyPI ``commonroad-vehicle-models``,
    with parameter set ``vehicle_set``). Any of them with an optional steering servo (first-order
    lag ``servo_tau``, rate limit ``servo_rate``) and actuation ``delay``."""
    model: str = "linear"
    vehicle_set: int = 2
    servo_tau: float = 0.0
    servo_rate: float = 0.0
    delay: float = 0.0
    substeps: int = 0
    initial_steering: float = 0.0
    friction: float = 1.0
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    cornering_scale: float = 1.0
    pacejka_c: float = 1.9
    pacejka_e: float = 0.97
    pacejka_b_front: float = 0.0
    pacejka_b_rear: float = 0.0

    def __post_init__(self):
        if self.model not in PLANT_MODELS:
            raise ParameterError(f"plant model {self.model!r} is not one of {', '.join(PLANT_MODELS)}")
        _check_ranges(self, PLANT_RANGES)
        for name in ("vehicle_set", "substeps"):
            v = getattr(self, name)
            if int(v) != v:
                raise ParameterError(f"{name} must be an integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in PLANT_RANGES:
            if name not in ("vehicle_set", "substeps"):
                object.__setattr__(self, name, float(getattr(self, name)))
        if self.model in COMMONROAD_MODELS and self.servo_tau <= 0.0:
            raise ParameterError(f"{self.model} takes the steering velocity as input: it needs a steering servo, "
                                 f"servo_tau > 0 (e.g. 0.05 s), got {self.servo_tau}")
        if self.servo_rate > 0.0 and self.servo_tau <= 0.0:
            raise ParameterError("servo_rate needs a servo: set servo_tau > 0 too")
        if self.friction != 1.0 and self.model in ("linear", "cr-st"):
            raise ParameterError(f"friction = {self.friction:g}: the {self.model} plant's tyres are linear (no friction "
                                 f"limit); friction applies to pacejka, cr-std and cr-mb")
        if self.model == "cr-mb" and (self.mass_scale != 1.0 or self.inertia_scale != 1.0):
            raise ParameterError("mass_scale / inertia_scale are not available for cr-mb (its sprung and unsprung "
                                 "masses and inertias are coupled parameters); use cr-st or cr-std")

    @property
    def servo(self) -> bool:
        return self.servo_tau > 0.0

    @property
    def is_default(self) -> bool:
        """The linear plant without servo or delay: the controller's own model (the fast RK4)."""
        return self.model == "linear" and not self.servo and self.delay == 0.0 and not self.scaled

    @property
    def scaled(self) -> bool:
        """Mass, inertia or cornering stiffness scaled away from the vehicle's own."""
        return (self.mass_scale, self.inertia_scale, self.cornering_scale) != (1.0, 1.0, 1.0)

    def label(self) -> str:
        name = self.model
        if self.model in COMMONROAD_MODELS:
            name += f" {self.vehicle_set} ({COMMONROAD_SETS[self.vehicle_set]})"
        elif self.model == "pacejka":
            name += f" (friction {self.friction:g}, C {self.pacejka_c:g}, E {self.pacejka_e:g})"
        extra = []
        if self.model in COMMONROAD_MODELS and self.friction != 1.0:
            extra.append(f"friction x{self.friction:g}")
        for key, what in (("mass_scale", "mass"), ("inertia_scale", "Iz"), ("cornering_scale", "cornering")):
            if getattr(self, key) != 1.0:
                extra.append(f"{what} x{getattr(self, key):g}")
        if self.servo:
            extra.append(f"servo {self.servo_tau:g} s" + (f", {self.servo_rate:g} rad/s" if self.servo_rate else ""))
        if self.delay:
            extra.append(f"delay {self.delay:g} s")
        return name + (f" [{'; '.join(extra)}]" if extra else "")

    def replace(self, **kw) -> "PlantConfig":
        return dataclasses.replace(self, **kw)


PLANT_KEYS = {f.name for f in dataclasses.fields(PlantConfig)}
