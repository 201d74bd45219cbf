# Plant "cr-st": the CommonRoad single-track (ST): linearised Pacejka-equivalent tyre stiffness with load transfer
# (PyPI commonroad-vehicle-models; Althoff & Wuersching, "CommonRoad: Vehicle Models", 2020).
# Parameter set: 1 Ford Escort, 2 BMW 320i, 3 VW Vanagon (`--plant-params 1|2|3`). The model's inputs are
# steering velocity and longitudinal acceleration: our steering-angle command drives it through a
# first-order servo (servo_tau), limited to the model's steering-velocity limits (and servo_rate if > 0).
plant:
  ros__parameters:
    model: cr-st
    vehicle_set: 2
    servo_tau: 0.05
    servo_rate: 0.0
    delay: 0.0
    initial_steering: 0.0
    substeps: 8
